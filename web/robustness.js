// Robustness runs (an agent unperturbed, the control, and under levels of perturbation
// factors, every run on the same seeds): their list, and one run's table and a plot of
// success against level per factor, with Wilson intervals and the control's rate as a line.

import { api } from "./api.js";
import { $, debounce, el, interval, pct, shortAgent } from "./dom.js";
import { selectJob } from "./jobs.js";
import { intervalSeries } from "./plot.js";
import { state } from "./state.js";
import { showView } from "./views.js";

/** Read GET /api/robustness into the list (hidden on a server without robustness runs). */
export async function loadRobustness() {
  let data;
  try {
    data = await api("GET", "/api/robustness");
  } catch (err) {
    if (err.status === 404) return;
    throw err;
  }
  state.robustnessRuns = new Map(data.data.map((r) => [r.id, r]));
  $("#robustness-card").hidden = false;
  $("#robustness-empty").hidden = data.data.length > 0;
  $("#robustness-table tbody").replaceChildren(...data.data.map((r) => el(
    "tr",
    { "data-robustness": r.id, class: r.id === state.robustness ? "selected" : "", onclick: () => showRobustness(r.id) },
    el("td", { class: "mono" }, el("button", { type: "button", class: "link-button mono", text: r.id, "aria-label": `show robustness run ${r.id}` })),
    el("td", { class: "agent", title: r.agent }, shortAgent(r.agent)),
    el("td", { class: "num", text: r.rows.length }),
    el("td", {}, el("span", { class: `badge ${r.status}`, text: r.status })),
  )));
}

/** Show robustness run `id` (GET /api/robustness/{id}) in the right column. */
export async function showRobustness(id) {
  const run = await api("GET", `/api/robustness/${encodeURIComponent(id)}`);
  state.robustness = id;
  showView("robustness");
  renderRobustness(run);
  for (const row of document.querySelectorAll("#robustness-table tr[data-robustness]")) row.classList.toggle("selected", row.dataset.robustness === id);
}

/** A job of a robustness run changed: read the list, and the run shown, again (at most every 300 ms). */
export const robustnessJobChanged = debounce(async (jobId) => {
  const shown = state.robustnessRuns.get(state.robustness);
  await loadRobustness();
  const jobs = shown ? [shown.control.job_id, ...shown.rows.map((r) => r.job_id)] : [];
  if (state.view === "robustness" && state.robustness && (!shown || jobs.includes(jobId))) await showRobustness(state.robustness);
}, 300);

const pValue = (p) => (p < 0.001 ? p.toExponential(1) : p.toFixed(3));
const signed = (d) => (d === null || d === undefined ? "–" : `${d > 0 ? "+" : ""}${(100 * d).toFixed(0)}%`);
const levelText = (level) => (typeof level === "object" && level !== null ? JSON.stringify(level) : String(level));

function renderRobustness(run) {
  $("#robustness-id").textContent = run.id;
  const badge = $("#robustness-status");
  badge.className = `badge ${run.status}`;
  badge.textContent = run.status;
  const c = run.control;
  $("#robustness-summary").textContent = `${shortAgent(run.agent)} on seed ${run.seed ?? "–"}: control ${pct(c.success_rate)} (${c.successes}/${c.n}, 95% interval ${interval(c.interval)}). `
    + `Each level against the control on the same seeds: exact McNemar, p Holm-corrected across the ${run.rows.length} rows; * differs at ${run.test.alpha}.`;
  const factors = [...new Set(run.rows.map((r) => r.factor))];
  $("#robustness-plots").replaceChildren(...factors.map((factor) => {
    const rows = run.rows.filter((r) => r.factor === factor);
    const box = el("div", { class: "plot-box", "data-factor": factor });
    const named = rows.some((r) => typeof r.level !== "number");
    intervalSeries(box, {
      label: `Success rate of ${run.id} against ${factor}, with Wilson 95% intervals; the dashed line is the control's rate (${pct(c.success_rate)}).`,
      points: rows.map((r) => ({
        x: r.level,
        name: levelText(r.level),
        value: r.success_rate,
        lo: r.interval?.[0] ?? null,
        hi: r.interval?.[1] ?? null,
        tip: `${factor} ${levelText(r.level)}: ${r.successes}/${r.n}, ${pct(r.success_rate)} (95% interval ${interval(r.interval)}); delta ${signed(r.delta)}, p (Holm) ${pValue(r.p_value)}`,
      })),
      named,
      xLabel: factor,
      yLabel: "success rate",
      reference: c.success_rate === null ? null : { value: c.success_rate, label: `control ${pct(c.success_rate)}` },
    });
    return el("figure", { class: "plot-figure" }, el("figcaption", { text: factor }), box);
  }));
  const jobCell = (jobId) => el("td", {}, el("button", { type: "button", class: "link-button mono", text: jobId, "aria-label": `open job ${jobId}`, onclick: () => selectJob(jobId) }));
  const rate = (r) => el("td", {}, `${pct(r.success_rate)} `, el("span", { class: "muted small ci", text: interval(r.interval) }));
  $("#robustness-rows tbody").replaceChildren(
    el("tr", { class: "control-row", "data-job": c.job_id },
      el("td", { text: "control" }), el("td", { text: "–" }), jobCell(c.job_id),
      el("td", {}, el("span", { class: `badge ${c.status}`, text: c.status })),
      el("td", { class: "num", text: `${c.successes}/${c.n}` }), rate(c), el("td", { text: "" }), el("td", { text: "" })),
    ...run.rows.map((r) => el(
      "tr",
      { "data-job": r.job_id, class: r.differs ? "differs" : "" },
      el("td", { text: r.factor }),
      el("td", { class: "num", text: levelText(r.level) }),
      jobCell(r.job_id),
      el("td", {}, el("span", { class: `badge ${r.status}`, text: r.status })),
      el("td", { class: "num", text: `${r.successes}/${r.n}` }),
      rate(r),
      el("td", { class: "num", text: signed(r.delta) }),
      el("td", { class: "num", text: `${pValue(r.p_value)}${r.differs ? " *" : ""}` }),
    )),
  );
}

/** The form's factors text as the request's `factors`: `default`, or `NAME=V1,V2 NAME2=V3`. */
export function parseFactors(text) {
  const words = text.trim().split(/\s+/).filter(Boolean);
  if (words.length === 1 && words[0] === "default") return "default";
  const factors = {};
  for (const word of words) {
    const [name, values = ""] = word.split("=", 2);
    factors[name] = values.split(",").filter(Boolean).map((v) => (Number.isNaN(Number(v)) ? v : Number(v)));
  }
  return factors;
}
