// The operator panel of a real-robot job: its prompt, the answers, the e-stop.

import { api } from "./api.js";
import { $, $$, el } from "./dom.js";
import { labelFields, operatorName, renderLabelExtras, setupOperatorName } from "./label.js";
import { FINAL, state } from "./state.js";

export async function loadPrompt() {
  const id = state.selected;
  if (!id) return;
  const job = state.jobs.get(id);
  // An answer and an SSE event can both reload the prompt; their responses may arrive out
  // of order, and an older one shown last would hide the newer prompt (no Stop button).
  const request = ++state.promptRequests;
  const data = await api("GET", `/api/jobs/${id}/prompt`);
  if (id !== state.selected || request !== state.promptRequests) return;
  state.prompt = data;
  renderOperator(job);
}

function renderOperator(job) {
  const panel = $("#operator-panel");
  const data = state.prompt;
  const prompt = data?.prompt;
  const stop = data?.stop;
  attend(prompt || null);
  const real = job?.real || (data && (prompt || stop));
  // A job its early-stopping rule decided stays on screen: the operator is told why it ended.
  panel.hidden = !real || (job && FINAL.has(job.status) && !prompt && !job.decision);
  if (panel.hidden) return;
  $("#operator-job").textContent = job ? job.id : "";
  const link = $("#operator-view-link");
  if (link && job) link.href = `/operator/${job.id}`;
  const message = $("#operator-message");
  const buttons = $("#operator-buttons");
  panel.dataset.kind = prompt?.kind || (stop ? "stop" : "idle");
  renderLabelExtras($("#operator-label"), prompt);
  // The same question stays as it is: a button re-made under a finger misses the tap.
  const shown = JSON.stringify([job?.id, job?.status, Boolean(job?.decision), prompt?.id, stop?.id]);
  if ((prompt || stop) && buttons.dataset.shown === shown) return finishRender(job);
  buttons.dataset.shown = shown;
  buttons.replaceChildren();
  if (prompt) {
    message.textContent = prompt.message;
    const labels = {
      ready: [["Start", "primary big", "ready"]],
      label: [["Yes", "yes big", "yes"], ["No", "no big", "no"]],
      confirm: [["Continue", "primary big", "yes"], ["Abort", "danger big", "no"]],
    }[prompt.kind] || [];
    prompt.choices.forEach((choice, i) => {
      const [text, cls, key] = labels[i] || [choice.action, "", ""];
      buttons.append(el("button", { type: "button", class: cls, "data-key": key, text, onclick: () => answer(prompt, choice) }));
    });
  } else if (stop) {
    message.textContent = stop.message.replace(": stop it?", "");
    buttons.append(el("button", { type: "button", class: "danger big", "data-key": "stop", text: "Stop episode", onclick: () => answer(stop, stop.choices[0]) }));
  } else if (job?.decision) {
    message.textContent = decisionText(job);
  } else if (job && job.status === "running") {
    message.textContent = "Episode running…";
  } else {
    message.textContent = job && FINAL.has(job.status) ? `Job ${job.status}.` : "Waiting for the worker…";
  }
  finishRender(job);
}

function finishRender(job) {
  $("#operator-note").textContent = state.promptNote;
  const robot = job?.spec?.env_args?.env_kwargs?.robot;
  $("#estop-row").hidden = !robot || FINAL.has(job.status);
}

/** What a job's early-stopping rule decided, in words ("" when it has not). */
export function decisionText(job) {
  const d = job?.decision;
  if (!d) return "";
  const rule = job.spec?.early_stop || {};
  const against = rule.versus ? `than job ${rule.versus}` : `${d.decided === "above" ? "above" : "below"} ${rule.target}`;
  const what = rule.versus ? `${d.decided} ${against}` : against;
  const unit = rule.versus ? "discordant pairs" : "episodes";
  const end = FINAL.has(job.status) ? "The job is done." : "The running episode finishes; no more start.";
  return `Decided: ${what} after ${d.decided_at} ${unit}; ${d.episodes_saved} episodes saved. ${end}`;
}

// Attention: an operator looking at the robot, not the screen, notices a new prompt: a short
// tone (made here, no file), a vibration where the device has one, a mark in the tab title.
let attended = null; // the prompt last announced
const baseTitle = document.title;

export function attend(prompt) {
  document.title = prompt ? `(!) ${prompt.message} · ${baseTitle}` : baseTitle;
  if (!prompt || prompt.id === attended) return;
  attended = prompt.id;
  if (navigator.vibrate) navigator.vibrate([120, 60, 120]);
  if (soundOn()) beep();
}

function soundOn() {
  return localStorage.getItem("dexdash-sound") !== "off";
}

let audio = null;

function beep() {
  try {
    audio = audio || new AudioContext();
    const tone = audio.createOscillator();
    const gain = audio.createGain();
    tone.frequency.value = 880;
    gain.gain.setValueAtTime(0.2, audio.currentTime);
    gain.gain.exponentialRampToValueAtTime(0.001, audio.currentTime + 0.35);
    tone.connect(gain).connect(audio.destination);
    tone.start();
    tone.stop(audio.currentTime + 0.35);
  } catch {
    // no audio output here: the title and the panel still show the prompt
  }
}

export function setupSoundToggle() {
  const toggle = $("#sound-toggle");
  if (!toggle) return;
  toggle.checked = soundOn();
  toggle.addEventListener("change", () => localStorage.setItem("dexdash-sound", toggle.checked ? "on" : "off"));
  // Browsers start audio only after a user gesture: the first tap or key unlocks it.
  const unlock = () => {
    audio = audio || new AudioContext();
    audio.resume?.();
  };
  document.addEventListener("pointerdown", unlock, { once: true });
  document.addEventListener("keydown", unlock, { once: true });
}

export function robotOf(id) {
  return state.jobs.get(id)?.spec?.env_args?.env_kwargs?.robot;
}

export async function robotCall(path, text) {
  const id = state.selected;
  try {
    const status = await api("POST", `/api/jobs/${id}/${path}`, path === "estop" ? { json: { reason: "e-stop from the dashboard" } } : {});
    $("#estop-state").textContent = status.estopped ? `e-stop latched (${status.estop_reason}): the robot holds` : text;
  } catch (err) {
    $("#estop-state").textContent = err.message;
  }
}

async function answer(prompt, choice) {
  const job = state.selected;
  try {
    const by = operatorName() || undefined;
    const extras = choice.action === "label" ? labelFields(prompt) : {};
    await api("POST", `/api/jobs/${job}/operator`, { json: { ...choice, ...extras, prompt_id: prompt.id, by } });
    state.promptNote = "";
  } catch (err) {
    const recorded = err.body?.prompt;
    if (err.status === 409 && recorded) {
      state.promptNote = `Already answered by ${recorded.answered_by}: ${JSON.stringify(recorded.answer)}. That answer counts.`;
    } else {
      state.promptNote = err.message;
    }
  }
  await loadPrompt();
}

setupOperatorName();

document.addEventListener("keydown", (e) => {
  if (e.target.closest("input,select,textarea,dialog") || e.ctrlKey || e.metaKey || e.altKey) return;
  if ($("#operator-panel").hidden) return;
  const key = e.key === " " ? ["ready", "stop"] : e.key === "y" ? ["yes"] : e.key === "n" ? ["no"] : null;
  if (!key) return;
  const button = $$("#operator-buttons button").find((b) => key.includes(b.dataset.key));
  if (button) {
    e.preventDefault();
    button.click();
  }
});
