// Compare: the selected jobs' success rates side by side, in a plot and a table.

import { api } from "./api.js";
import { $, el, interval, pct, rateBar, shortAgent } from "./dom.js";
import { intervalRows, percent } from "./plot.js";
import { state } from "./state.js";
import { showView } from "./views.js";

export async function showCompare() {
  const ids = [...state.compare];
  const query = ids.map((id) => `job=${encodeURIComponent(id)}`).join("&");
  const data = await api("GET", `/api/compare?${query}`);
  showView("compare");
  intervalRows($("#compare-plot"), {
    label: `Success rates of ${data.jobs.length} jobs with their Wilson 95% intervals: `
      + data.jobs.map((j) => `${j.id} ${pct(j.success_rate)}`).join(", "),
    rows: data.jobs.map((j) => ({
      name: `${j.id} · ${shortAgent(j.agent)}`,
      value: j.success_rate,
      lo: j.ci95?.[0] ?? null,
      hi: j.ci95?.[1] ?? null,
      tip: `job ${j.id} (${shortAgent(j.agent)}): ${j.successes}/${j.n}, ${pct(j.success_rate)} (95% interval ${interval(j.ci95)})`,
    })),
    xLabel: "success rate (Wilson 95% interval)",
    format: percent,
  });
  const body = $("#compare-table tbody");
  body.replaceChildren(...data.jobs.map((j) => el(
    "tr",
    {},
    el("td", { class: "mono", text: j.id }),
    el("td", { class: "agent", text: shortAgent(j.agent) }),
    el("td", { text: j.env_name || "" }),
    el("td", { class: "num", text: j.dp_eval_steps ?? "" }),
    el("td", { class: "num", text: `${j.successes}/${j.n}` }),
    el("td", {}, `${pct(j.success_rate)} `, el("span", { class: "muted small ci", text: interval(j.ci95) })),
    el("td", {}, rateBar(j.success_rate, j.ci95)),
  )));
  const pairs = $("#pairs-table tbody");
  pairs.replaceChildren(...data.pairs.map((p) => el(
    "tr",
    {},
    el("td", { class: "mono", text: `${p.a} vs ${p.b}` }),
    el("td", {}, ...testLabel(p)),
    el("td", { class: "num", text: p.p_value < 0.001 ? p.p_value.toExponential(1) : p.p_value.toFixed(3) }),
    el("td", { class: p.significant ? "yes" : "muted", text: p.significant ? "significant" : "not significant" }),
  )));
  $("#compare-note").textContent = "Exact two-sided tests: McNemar on the episodes two jobs ran from the same seeds (same task and base seed), else Fisher's; "
    + `significant below ${data.alpha_bonferroni.toPrecision(2)}` + (data.pairs.length > 1 ? ` (${data.alpha} split over ${data.pairs.length} pairs, Bonferroni).` : ".");
}

// "paired (McNemar)" over "40 pairs, 7 vs 2 discordant", or "unpaired (Fisher)".
function testLabel(p) {
  if (p.test !== "mcnemar_exact") return ["unpaired (Fisher)"];
  const [a, b] = p.discordant;
  return ["paired (McNemar)", el("div", { class: "muted small", text: `${p.n_pairs} pairs, ${a} vs ${b} discordant` })];
}
