// The leaderboard of a task: its agents ranked by a Bradley-Terry model of their paired
// episodes, with their best job and all their episodes pooled, in a plot and a table.

import { api } from "./api.js";
import { $, el, interval, pct, shortAgent } from "./dom.js";
import { selectJob } from "./jobs.js";
import { intervalRows } from "./plot.js";
import { state } from "./state.js";
import { showView } from "./views.js";

/** The tasks the jobs were run on, most jobs first. */
export function jobTasks() {
  const counts = new Map();
  for (const job of state.jobs.values()) {
    const task = job.spec.env_args?.env_name;
    if (task) counts.set(task, (counts.get(task) || 0) + 1);
  }
  return [...counts.keys()].sort((a, b) => counts.get(b) - counts.get(a) || a.localeCompare(b));
}

/** Show the leaderboard of `task` (default: the selected job's task, else the most used). */
export async function showLeaderboard(task) {
  const tasks = jobTasks();
  const selected = state.jobs.get(state.selected)?.spec.env_args?.env_name;
  task = task || (tasks.includes(selected) ? selected : tasks[0]);
  if (!task) return;
  const picker = $("#leaderboard-task");
  picker.replaceChildren(...[...new Set([task, ...tasks])].map((t) => el("option", { value: t, text: t })));
  picker.value = task;
  const data = await api("GET", `/api/leaderboard?task=${encodeURIComponent(task)}`);
  if (picker.value !== task) return; // another task was picked meanwhile
  showView("leaderboard");
  renderLeaderboard(data);
}

function renderLeaderboard(data) {
  const ranked = data.agents.filter((a) => a.bt);
  const box = $("#leaderboard-plot");
  box.hidden = ranked.length === 0;
  if (ranked.length) {
    intervalRows(box, {
      label: `Bradley-Terry scores of ${ranked.length} agents on ${data.task}, with 95% intervals, from ${data.n_pairs} paired episodes: `
        + ranked.map((a) => `${a.bt.rank}. ${shortAgent(a.agent)} ${a.bt.score.toFixed(2)}`).join(", "),
      rows: ranked.map((a) => ({
        name: `${a.bt.rank}. ${shortAgent(a.agent)}`,
        value: a.bt.score,
        lo: a.bt.ci95[0],
        hi: a.bt.ci95[1],
        tip: `${shortAgent(a.agent)}: ${a.bt.score.toFixed(2)} (95% interval ${a.bt.ci95[0].toFixed(2)} to ${a.bt.ci95[1].toFixed(2)})`,
      })),
      xLabel: "Bradley-Terry log-strength (95% interval)",
      domain: null,
    });
  }
  $("#leaderboard-table tbody").replaceChildren(...data.agents.map((a) => el(
    "tr",
    { "data-agent": a.agent },
    el("td", { class: "num", text: a.bt ? a.bt.rank : "–" }),
    el("td", { class: "agent", title: a.agent, text: shortAgent(a.agent) }),
    el("td", {}, a.bt ? `${a.bt.score.toFixed(2)} ` : el("span", { class: "muted", text: "no paired episodes" }),
      a.bt ? el("span", { class: "muted small ci", text: `${a.bt.ci95[0].toFixed(2)} to ${a.bt.ci95[1].toFixed(2)}` }) : null),
    el("td", {}, `${pct(a.best.success_rate)} (${a.best.successes}/${a.best.n}) `,
      el("button", { type: "button", class: "link-button mono small", text: a.best.job_id, "aria-label": `open job ${a.best.job_id}`, onclick: () => selectJob(a.best.job_id) })),
    el("td", {}, `${pct(a.pooled.success_rate)} (${a.pooled.successes}/${a.pooled.n}) `, el("span", { class: "muted small ci", text: interval(a.pooled.ci95) })),
  )));
  const note = $("#leaderboard-note");
  note.replaceChildren(
    `Scores are Bradley-Terry log-strengths fitted to ${data.n_pairs} paired episodes (jobs of ${data.task} run from the same seeds; a pair counts when one agent succeeded and the other failed). `
      + `"All its episodes" pools every job of the agent on this task.`,
  );
  if (data.comparisons.length) {
    note.append(el("details", { class: "head-to-head" }, el("summary", { text: `Head to head (${data.comparisons.length})` }),
      el("ul", {}, ...data.comparisons.map((c) => el("li", { text: `${shortAgent(c.a)} ${c.wins_a} – ${c.wins_b} ${shortAgent(c.b)}` })))));
  }
}
