// A job's plots: its success rate with the Wilson 95% interval, histograms of its episodes'
// lengths (steps and seconds), policy latency and (under a timing model) stalled steps, and,
// for a job that may stop early, the confidence sequence narrowing with the episodes until
// it decides.

import { $, pct } from "./dom.js";
import { decisionText } from "./operator.js";
import { bandOverEpisodes, clearChart, histogram, intervalRows, percent } from "./plot.js";

const BOXES = ["#plot-success", "#plot-steps", "#plot-seconds", "#plot-latency"];

/** Draw the plots of `job` from its `episodes` (GET /api/jobs/{id}/episodes). */
export function renderJobPlots(job, episodes) {
  const done = episodes.filter((e) => e.job_id === job.id && e.status === "completed" && e.stats);
  // Nothing to plot before an episode completes (unless a rule has a history to show).
  $("#job-plots").hidden = done.length === 0 && !job.early_stop;
  renderEarlyStop(job);
  for (const selector of BOXES) $(selector).closest("figure").hidden = done.length === 0;
  if (!done.length) {
    for (const selector of BOXES) clearChart($(selector));
    return;
  }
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
  renderStalled(job, done);
}

// A job under a timing model (or on a real robot): the steps each episode held its last
// command while the policy was still thinking.
function renderStalled(job, done) {
  const timed = done.filter((e) => e.stats.stalled_steps !== undefined);
  const box = $("#plot-stalled");
  box.closest("figure").hidden = timed.length === 0;
  if (!timed.length) {
    clearChart(box);
    return;
  }
  const stalled = timed.map((e) => e.stats.stalled_steps);
  const late = timed.reduce((sum, e) => sum + (e.stats.late_chunks || 0), 0);
  histogram(box, {
    label: `Stalled steps of job ${job.id} (${timingText(job.spec.timing) || "real robot"}): ${timed.length} episodes, ${Math.min(...stalled)} to ${Math.max(...stalled)} steps held, ${late} late chunks in all`,
    values: stalled, xLabel: "stalled steps per episode", integer: true, unit: " steps",
  });
}

/** A job's timing model in words ("100 ms + U(0, 20) ms", "realtime"), or "" for none. */
export function timingText(timing) {
  if (!timing) return "";
  if (timing.realtime) return "realtime: measured wall time, not reproducible";
  const jitter = timing.jitter_ms ? ` + U(0, ${timing.jitter_ms}) ms` : "";
  return `latency ${timing.latency_ms} ms${jitter}`;
}

/**
 * What a job's early-stopping rule says, in words: its decision as the operator is told it
 * ("Decided: above 0.8 after 23 episodes; 27 episodes saved. …"), else why it goes on.
 */
export function earlyStopText(job) {
  const es = job.early_stop;
  if (job.decision) return decisionText(job);
  const [lo, hi] = es.interval;
  const [unit, quantity, reference] = es.rule === "target"
    ? ["episodes", "the success rate", `the target ${es.target}`]
    : ["discordant pairs", `the chance of winning a discordant pair against job ${es.versus}`, "an even 0.5"];
  return `Not decided after ${es.n} ${unit}: ${quantity} is between ${lo.toFixed(2)} and ${hi.toFixed(2)} `
    + `(${pct(1 - es.level)} confidence sequence), which holds ${reference}.`;
}

function renderEarlyStop(job) {
  const es = job.early_stop;
  const box = $("#early-stop");
  box.hidden = !es;
  if (!es) {
    clearChart($("#plot-early-stop"));
    return;
  }
  const text = earlyStopText(job);
  $("#early-stop-text").textContent = text;
  // A target rule counts episodes, a versus rule the discordant pairs with the other job
  // (how many there will be is not known: the axis ends at the last one).
  const target = es.rule === "target";
  const reference = target ? { value: es.target, label: `target ${es.target}` } : { value: 0.5, label: "even (0.5)" };
  const decidedAt = es.decided_at ?? es.n;
  bandOverEpisodes($("#plot-early-stop"), {
    label: `The always-valid ${pct(1 - es.level)} confidence sequence of job ${job.id} over ${es.n} ${target ? "episodes" : "discordant pairs"}, against ${reference.label}. ${text}`,
    history: es.history,
    nMax: Math.max(target ? job.n_episodes : 0, es.n, decidedAt, 1),
    xLabel: target ? "episodes" : `discordant pairs with job ${es.versus}`,
    yLabel: target ? "success rate" : "P(this job wins a pair)",
    reference,
    decision: es.decided ? { n: decidedAt, label: `${es.decided} after ${decidedAt}`, notRunFrom: target ? es.n : null } : null,
  });
}
