// A job's plots: its success rate with the Wilson 95% interval, histograms of its episodes'
// lengths (steps and seconds) and policy latency, and, for a job that may stop early, the
// confidence sequence narrowing with the episodes until it decides.

import { $, pct } from "./dom.js";
import { bandOverEpisodes, clearChart, histogram, intervalRows, percent } from "./plot.js";

const BOXES = ["#plot-success", "#plot-steps", "#plot-seconds", "#plot-latency"];

/** Draw the plots of `job` from its `episodes` (GET /api/jobs/{id}/episodes). */
export function renderJobPlots(job, episodes) {
  const done = episodes.filter((e) => e.job_id === job.id && e.status === "completed" && e.stats);
  const section = $("#job-plots");
  renderEarlyStop(job);
  $("#plots-empty").hidden = done.length > 0;
  for (const selector of BOXES) $(selector).closest("figure").hidden = done.length === 0;
  if (!done.length) {
    for (const selector of BOXES) clearChart($(selector));
    return;
  }
  section.hidden = false;
  const target = job.early_stop?.rule === "target" ? job.early_stop.target : null;
  const [lo, hi] = job.success_rate_ci95 || [null, null];
  intervalRows($("#plot-success"), {
    label: `Success rate of job ${job.id}: ${pct(job.success_rate)}, 95% interval ${pct(lo)} to ${pct(hi)}, over ${job.progress.completed} episodes`,
    rows: [{ name: `${job.progress.successes}/${job.progress.completed}`, value: job.success_rate, lo, hi,
      tip: `${pct(job.success_rate)} (Wilson 95% interval ${pct(lo)}–${pct(hi)})` }],
    xLabel: target === null ? "success rate (Wilson 95% interval)" : `success rate (Wilson 95% interval); dashed: target ${pct(target)}`,
    format: percent,
    reference: target,
  });
  const n = `${done.length} episode${done.length === 1 ? "" : "s"}`;
  const steps = done.map((e) => e.stats.steps);
  histogram($("#plot-steps"), {
    label: `Episode lengths of job ${job.id} in steps: ${n}, ${Math.min(...steps)} to ${Math.max(...steps)} steps`,
    values: steps, xLabel: "steps per episode", integer: true, unit: " steps",
  });
  const seconds = done.map((e) => e.stats.seconds);
  histogram($("#plot-seconds"), {
    label: `Episode lengths of job ${job.id} in seconds: ${n}, ${Math.min(...seconds).toFixed(2)} to ${Math.max(...seconds).toFixed(2)} s`,
    values: seconds, xLabel: "seconds per episode", unit: " s",
  });
  // The API gives each episode's mean latency, not every call's: one value per episode.
  const latency = done.filter((e) => e.stats.steps > 0).map((e) => 1000 * e.stats.policy_latency_mean_s);
  const latencyFigure = $("#plot-latency").closest("figure");
  latencyFigure.hidden = latency.length === 0;
  if (latency.length) {
    histogram($("#plot-latency"), {
      label: `Policy latency of job ${job.id}: the mean of each of ${latency.length} episodes, ${Math.min(...latency).toPrecision(2)} to ${Math.max(...latency).toPrecision(2)} ms`,
      values: latency, xLabel: "mean policy latency per episode (ms)", unit: " ms",
    });
  }
}

/** What an early-stopping rule decided, in words ("decided above 80% after 23 episodes; 27 episodes saved"). */
export function earlyStopText(es) {
  const what = es.rule === "target" ? pct(es.target) : `job ${es.versus}`;
  const saved = es.episodes_saved ? `; ${es.episodes_saved} episode${es.episodes_saved === 1 ? "" : "s"} saved` : "";
  if (es.decided) {
    const relation = { above: "above", below: "below", better: "better than", worse: "worse than" }[es.decided] || es.decided;
    return `Decided ${relation} ${what} after ${es.n} episodes${saved}.`;
  }
  const [lo, hi] = es.interval;
  const quantity = es.rule === "target" ? "the success rate" : `P(wins a discordant pair against job ${es.versus})`;
  return `Not decided after ${es.n} episodes: ${quantity} is between ${pct(lo)} and ${pct(hi)}, which holds ${es.rule === "target" ? what : "50%"}.`;
}

function renderEarlyStop(job) {
  const es = job.early_stop;
  const box = $("#early-stop");
  box.hidden = !es;
  if (!es) {
    clearChart($("#plot-early-stop"));
    return;
  }
  $("#early-stop-text").textContent = earlyStopText(es);
  const reference = es.rule === "target" ? { value: es.target, label: `target ${pct(es.target)}` } : { value: 0.5, label: "even (50%)" };
  const confidence = es.level < 0.5 ? 1 - es.level : es.level; // a level given as alpha or as coverage
  const yLabel = es.rule === "target" ? "success rate" : `P(wins vs ${es.versus})`;
  const decision = es.decided ? { n: es.n, label: `${es.decided} after ${es.n}` } : null;
  bandOverEpisodes($("#plot-early-stop"), {
    label: `Always-valid ${pct(confidence)} confidence sequence of job ${job.id} over ${es.n} episodes, against ${reference.label}. ${earlyStopText(es)}`,
    history: es.history,
    nMax: Math.max(job.n_episodes, es.n, 1),
    yLabel,
    reference,
    decision,
  });
}
