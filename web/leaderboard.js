// The leaderboard of a task: its agents ranked by a Bradley-Terry model of their paired
// episodes, with their best job and all their episodes pooled, in a plot and a table.

import { api } from "./api.js";
import { $, el, interval, pct, shortAgent } from "./dom.js";
import { selectJob } from "./jobs.js";
import { intervalRows } from "./plot.js";
import { state } from "./state.js";
import { showView } from "./views.js";

let asked = 0; // leaderboards requested: only the newest one's answer is shown

/**
 * Show the leaderboard of `task` (default: the selected job's task, else the server's pick,
 * the most used); the picker lists the tasks that jobs ran (the answer's `tasks`).
 */
export async function showLeaderboard(task) {
  task = task || state.jobs.get(state.selected)?.spec.env_args?.env_name;
  const request = ++asked;
  const data = await api("GET", task ? `/api/leaderboard?task=${encodeURIComponent(task)}` : "/api/leaderboard");
  if (request !== asked) return;
  const picker = $("#leaderboard-task");
  const tasks = data.task && !data.tasks.includes(data.task) ? [data.task, ...data.tasks] : data.tasks;
  picker.replaceChildren(...tasks.map((t) => el("option", { value: t, text: t })));
  picker.value = data.task ?? "";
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
      reference: 0, // the scores have mean zero over the ranked agents
    });
  }
  $("#leaderboard-table tbody").replaceChildren(...data.agents.map((a) => el(
    "tr",
    { "data-agent": a.agent },
    el("td", { class: "num", text: a.bt ? a.bt.rank : "–" }),
    el("td", { class: "agent", title: a.agent, text: shortAgent(a.agent) }),
    el("td", {}, a.bt ? `${a.bt.score.toFixed(2)} ` : el("span", { class: "muted", text: "no paired episodes" }),
      a.bt ? el("span", { class: "muted small ci", text: `${a.bt.ci95[0].toFixed(2)} to ${a.bt.ci95[1].toFixed(2)}` }) : null,
      a.bt_preference ? el("div", { class: "small bt-preference", text: `by duel preference: ${a.bt_preference.score.toFixed(2)} (rank ${a.bt_preference.rank})` }) : null),
    el("td", {}, `${pct(a.best.success_rate)} (${a.best.successes}/${a.best.n}) `,
      el("button", { type: "button", class: "link-button mono small", text: a.best.job_id, "aria-label": `open job ${a.best.job_id}`, onclick: () => selectJob(a.best.job_id) })),
    el("td", {}, `${pct(a.pooled.success_rate)} (${a.pooled.successes}/${a.pooled.n}) `, el("span", { class: "muted small ci", text: interval(a.pooled.ci95) })),
  )));
  const note = $("#leaderboard-note");
  if (!data.agents.length) {
    note.replaceChildren(data.task ? `No episode of ${data.task} has completed yet.` : "No job has run yet.");
    return;
  }
  note.replaceChildren(
    `Scores are Bradley-Terry log-strengths (the dashed line, 0, is the average agent) fitted to the ${data.n_pairs} pairs of episodes that agents ran on ${data.task} from the same seeds (a pair weighs when one succeeded and the other failed). `
      + `"All its episodes" pools every job of the agent on this task.`,
  );
  if (data.n_preferences) {
    note.append(` Scores "by duel preference" are a separate Bradley-Terry fit to the preferences of ${data.n_preferences} pairs of blind duels on ${data.task} (not to their successes).`);
  }
  if (data.comparisons.length) {
    note.append(el("details", { class: "head-to-head" }, el("summary", { text: `Head to head (${data.comparisons.length})` }),
      el("ul", {}, ...data.comparisons.map((c) => el("li", { text: `${shortAgent(c.a)} ${c.wins_a} – ${c.wins_b} ${shortAgent(c.b)}` })))));
  }
}
