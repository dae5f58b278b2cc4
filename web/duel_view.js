// The operator's view of a blind duel at a robot (/duel, /duel/<id>): for a phone or tablet
// by the robot. It names the policies only as the duel does, "policy 1" (run first in a
// pair) and "policy 2", until the duel ends; then the result names the agents. The question
// comes from the server (`GET /api/duels/<id>/prompt`) with the answers it takes.

import { api, setupTokenButton } from "./api.js";
import { $, el, pct } from "./dom.js";
import { labelFields, operatorName, renderLabelExtras } from "./label.js";
import { attend, setupSoundToggle } from "./operator.js";
import { FINAL } from "./state.js";
import { loadViewer, viewerUrl } from "./viewer.js";

const POLL_MS = 1000;
const view = { id: null, prompt: null, duel: null, note: "", shown: "" };

// The buttons of each kind of question: text, class, keyboard key (`operator.js`'s keys).
const BUTTONS = {
  reset: (p) => [[`Start policy ${p.policy}`, "primary big", "ready"]],
  stop: (p) => [[`Stop policy ${p.policy}`, "danger big", "stop"]],
  label: () => [["Yes", "yes big", "yes"], ["No", "no big", "no"]],
  confirm: () => [["Continue", "primary big", "yes"], ["Abort", "danger big", "no"]],
  preference: () => [["Policy 1", "primary big choice", ""], ["Policy 2", "primary big choice", ""], ["Tie", "big choice", ""]],
};

/** The label panel's prompt (label.js keeps a draft per prompt id). */
function labelPrompt(prompt) {
  return prompt.kind === "label" ? { id: `${prompt.pair}:${prompt.policy}`, kind: "label", tags: prompt.tags } : null;
}

async function pickDuel() {
  const duels = (await api("GET", "/api/duels?limit=50")).data.filter((d) => d.real);
  const active = duels.filter((d) => d.blind);
  const duel = active[0] || null;
  $("#duel-others").replaceChildren(...active.slice(1).map((d) => el("a", { class: "op-job", href: `/duel/${d.id}`, text: `duel ${d.id} (${d.status.replace("_", " ")})` })));
  if (!duel) {
    $("#operator-message").textContent = "No duel at the robot is running.";
    return;
  }
  view.id = duel.id;
  history.replaceState(null, "", `/duel/${duel.id}`);
}

function renderPrompt() {
  const prompt = view.prompt;
  const panel = $("#operator-panel");
  panel.dataset.kind = prompt.kind === "reset" ? "ready" : prompt.kind;
  $("#duel-id").textContent = view.id;
  $("#duel-where").textContent = prompt.pair === null ? prompt.status.replace("_", " ") : `pair ${prompt.pair}${prompt.policy ? ` · policy ${prompt.policy}` : ""}`;
  const asking = !["wait", "ended"].includes(prompt.kind);
  attend(asking ? { id: `${prompt.kind}:${prompt.pair}:${prompt.policy}`, message: prompt.message } : null);
  renderLabelExtras($("#operator-label"), labelPrompt(prompt));
  $("#operator-note").textContent = view.note;
  // The same question keeps its buttons: one re-made under a finger misses the tap.
  const shown = JSON.stringify([prompt.kind, prompt.pair, prompt.policy, prompt.message]);
  if (view.shown === shown) return;
  view.shown = shown;
  $("#operator-message").textContent = prompt.message;
  const labels = (BUTTONS[prompt.kind] || (() => []))(prompt);
  $("#operator-buttons").replaceChildren(
    ...prompt.choices.map((choice, i) => {
      const [text, cls, key] = labels[i] || [choice.action, "", ""];
      return el("button", { type: "button", class: cls, "data-key": key, text, onclick: () => answer(prompt, choice) });
    }),
  );
}

function sideText(side) {
  if (side.status !== "completed") return side.status;
  const parts = [side.success === null ? "?" : side.success ? "✓ success" : "✗ failure"];
  if (side.progress !== null) parts.push(`progress ${side.progress}`);
  if (side.tags.length) parts.push(side.tags.join(", "));
  return parts.join(" · ");
}

function renderDuel() {
  const duel = view.duel;
  const better = { 1: "policy 1", 2: "policy 2", tie: "tie" };
  $("#duel-pairs").replaceChildren(
    ...duel.pairs.map((pair) =>
      el("tr", {},
        el("th", { scope: "row", text: `${pair.index}` }),
        ...pair.sides.map((side) => el("td", { text: (duel.blind ? "" : `${side.agent}: `) + sideText(side) })),
        el("td", { text: pair.preference ? better[pair.preference] : "" })),
    ),
  );
  $("#duel-blind-note").hidden = !duel.blind;
  $("#duel-kind").textContent = duel.blind ? "Blind duel" : "Duel";
  const result = $("#duel-result");
  result.hidden = !duel.result;
  if (duel.result) result.replaceChildren(...resultRows(duel.result));
  $("#estop-row").hidden = !duel.robot_agent || FINAL.has(duel.status);
}

function resultRows(r) {
  const p = (x) => (x === null ? "–" : x.toFixed(3));
  const progress = (x) => (x === null ? "–" : x.toFixed(0));
  return [
    el("h2", { text: "Result" }),
    el("table", { class: "duel-result" },
      el("thead", {}, el("tr", {}, el("th", { scope: "col", text: "agent" }), el("th", { scope: "col", text: "preferred" }), el("th", { scope: "col", text: "success" }), el("th", { scope: "col", text: "progress" }))),
      el("tbody", {}, r.agents.map((agent, k) =>
        el("tr", {},
          el("th", { scope: "row", class: "duel-agent", text: agent }),
          el("td", { text: `${r.wins[k]} of ${r.n_pairs}` }),
          el("td", { text: `${pct(r.success[k].success_rate)} (${r.success[k].successes}/${r.success[k].n})` }),
          el("td", { text: progress(r.progress[k]) }))))),
    el("p", { class: "small", text: `${r.ties} ties · sign test p = ${p(r.sign_test_p)} · paired successes (McNemar): ${r.discordant[0]} vs ${r.discordant[1]} discordant pairs, p = ${p(r.mcnemar_p)} · preferences: ${r.preference_rule}` }),
  ];
}

function showScene() {
  const url = viewerUrl();
  const box = $("#viewer-box");
  box.hidden = !url || !view.duel || FINAL.has(view.duel.status);
  if (box.hidden) return;
  const frame = $("#viewer-frame");
  if (frame.getAttribute("src") !== url) frame.src = url;
  $("#viewer-link").href = url;
}

async function answer(prompt, choice) {
  try {
    const extras = choice.action === "label" ? labelFields(labelPrompt(prompt)) : {};
    view.prompt = await api("POST", `/api/duels/${view.id}/operator`, { json: { ...choice, ...extras, by: operatorName() || undefined } });
    view.note = "";
  } catch (err) {
    view.note = err.status === 409 ? `Not recorded: ${err.message}` : err.message;
  }
  await refresh();
}

let polls = 0;

async function refresh() {
  if (!view.id) await pickDuel();
  if (!view.id) return;
  const [prompt, duel] = await Promise.all([api("GET", `/api/duels/${view.id}/prompt`), polls++ % 2 === 0 || !view.duel ? api("GET", `/api/duels/${view.id}`) : view.duel]);
  view.prompt = prompt;
  view.duel = duel;
  const status = $("#server-status");
  status.textContent = "live";
  status.className = "server-status live";
  renderPrompt();
  renderDuel();
  showScene();
}

async function poll() {
  try {
    await refresh();
  } catch (err) {
    $("#server-status").textContent = `error: ${err.message}`;
    $("#server-status").className = "server-status down";
  }
  setTimeout(poll, POLL_MS);
}

async function start() {
  view.id = location.pathname.split("/")[2] || null;
  setupSoundToggle();
  setupTokenButton();
  $("#estop-button").addEventListener("click", async () => {
    try {
      const stopped = await api("POST", `/api/duels/${view.id}/estop`, { json: { reason: "e-stop from the duel" } });
      $("#estop-state").textContent = stopped.estopped ? `e-stop latched (${stopped.reason}): the robot holds` : "";
    } catch (err) {
      $("#estop-state").textContent = err.message;
    }
  });
  await loadViewer();
  await poll();
}

start();
