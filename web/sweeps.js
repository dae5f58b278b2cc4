// Sweeps (one job spec over several agents, such as the checkpoints of a training run, on the
// same seeds): their list, and one sweep's success rate against training epoch, the best
// point marked and whether it beats the runner-up.

import { api } from "./api.js";
import { $, debounce, el, interval, pct, shortAgent } from "./dom.js";
import { selectJob } from "./jobs.js";
import { intervalSeries } from "./plot.js";
import { state } from "./state.js";
import { showView } from "./views.js";

/** Read GET /api/sweeps into the list (the list stays hidden on a server without sweeps). */
export async function loadSweeps() {
  let data;
  try {
    data = await api("GET", "/api/sweeps");
  } catch (err) {
    if (err.status === 404) return;
    throw err;
  }
  state.sweeps = new Map(data.data.map((s) => [s.id, s]));
  $("#sweeps-card").hidden = false;
  $("#sweeps-empty").hidden = data.data.length > 0;
  $("#sweeps-table tbody").replaceChildren(...data.data.map((s) => el(
    "tr",
    { "data-sweep": s.id, class: s.id === state.sweep ? "selected" : "", onclick: () => showSweep(s.id) },
    el("td", { class: "mono" }, el("button", { type: "button", class: "link-button mono", text: s.id, "aria-label": `show sweep ${s.id}` })),
    el("td", { class: "num", text: s.points.length }),
    el("td", {}, el("span", { class: `badge ${s.status}`, text: s.status })),
    el("td", { class: "agent", title: s.best?.agent || "" }, s.best ? `${pointName(s.best)} · ${pct(s.best.success_rate)}` : "–"),
  )));
}

/** Show sweep `id` (GET /api/sweeps/{id}) in the right column. */
export async function showSweep(id) {
  const sweep = await api("GET", `/api/sweeps/${encodeURIComponent(id)}`);
  state.sweep = id;
  showView("sweep");
  renderSweep(sweep);
  for (const row of document.querySelectorAll("#sweeps-table tr[data-sweep]")) row.classList.toggle("selected", row.dataset.sweep === id);
}

/** A job of a sweep changed: read the list, and the sweep shown, again (at most every 300 ms). */
export const sweepJobChanged = debounce(async (jobId) => {
  const shown = state.sweeps.get(state.sweep);
  await loadSweeps();
  if (state.view === "sweep" && state.sweep && (!shown || shown.job_ids.includes(jobId))) await showSweep(state.sweep);
}, 300);

// A point's name: its epoch when known, else its agent.
const pointName = (p) => (p.epoch !== null && p.epoch !== undefined ? `epoch ${p.epoch}` : shortAgent(p.agent));

function renderSweep(sweep) {
  $("#sweep-id").textContent = sweep.id;
  const badge = $("#sweep-status");
  badge.className = `badge ${sweep.status}`;
  badge.textContent = sweep.status;
  $("#sweep-summary").textContent = summary(sweep);
  // Epochs along the axis when every checkpoint says its own; else the agents in order.
  const named = sweep.points.some((p) => p.epoch === null || p.epoch === undefined);
  intervalSeries($("#sweep-plot"), {
    label: `Success rate of sweep ${sweep.id} against ${named ? "agent" : "training epoch"}, with Wilson 95% intervals: ${sweep.points.length} points. ${summary(sweep)}`,
    points: sweep.points.map((p) => ({
      x: p.epoch,
      name: named ? shortAgent(p.agent) : String(p.epoch),
      value: p.success_rate,
      lo: p.ci95?.[0] ?? null,
      hi: p.ci95?.[1] ?? null,
      best: p.job_id === sweep.best?.job_id,
      tip: `${pointName(p)} (${shortAgent(p.agent)}): ${p.successes}/${p.n}, ${pct(p.success_rate)} (95% interval ${interval(p.ci95)})`,
    })),
    named,
    xLabel: named ? "agent" : "training epoch",
    yLabel: "success rate",
  });
  $("#sweep-table tbody").replaceChildren(...sweep.points.map((p) => el(
    "tr",
    { "data-job": p.job_id, class: p.job_id === sweep.best?.job_id ? "best-row" : "" },
    el("td", { class: "num", text: p.epoch ?? "–" }),
    el("td", { class: "agent", title: p.agent }, shortAgent(p.agent), p.job_id === sweep.best?.job_id ? el("span", { class: "tag best-tag", text: "best" }) : null),
    el("td", {}, el("button", { type: "button", class: "link-button mono", text: p.job_id, "aria-label": `open job ${p.job_id}`, onclick: () => selectJob(p.job_id) })),
    el("td", {}, el("span", { class: `badge ${p.status}`, text: p.status })),
    el("td", { class: "num", text: `${p.successes}/${p.n}` }),
    el("td", {}, `${pct(p.success_rate)} `, el("span", { class: "muted small ci", text: interval(p.ci95) })),
  )));
}

/** The sweep's verdict in words: the best point, and whether it is told apart from the runner-up. */
export function summary(sweep) {
  const best = sweep.best;
  if (!best) return "No agent has a completed episode yet.";
  const c = sweep.comparison;
  const tied = Boolean(sweep.runner_up && c?.tied);
  const parts = [`${tied ? "Tied on success rate; first by the tie-break (the higher interval bound, then the earlier epoch)" : "Best"}: ${pointName(best)}${best.epoch !== null && best.epoch !== undefined ? ` (${shortAgent(best.agent)})` : ""}, ${pct(best.success_rate)} (${best.successes}/${best.n}, 95% interval ${interval(best.ci95)}).`];
  if (sweep.runner_up && c) {
    const p = c.p_value < 0.001 ? c.p_value.toExponential(1) : c.p_value.toFixed(3);
    parts.push(`Against the runner-up, ${pointName(sweep.runner_up)}: exact McNemar p = ${p} over ${c.n_pairs} paired episodes (${c.discordant[0]} vs ${c.discordant[1]} discordant), `
      + (c.distinguishable ? "distinguishable." : "not distinguishable: more episodes would tell."));
  }
  return parts.join(" ");
}
