// The new-job form: agents, tasks, cameras, uploads, field errors.

import { api } from "./api.js";
import { $, $$, el } from "./dom.js";
import { selectJob } from "./jobs.js";
import { loadRobustness, parseFactors, showRobustness } from "./robustness.js";
import { loadSweeps, showSweep } from "./sweeps.js";
import { state } from "./state.js";

// The form's number fields and the job request's fields whose bounds they take.
const BOUNDED = { n_rollouts: "n_rollouts", horizon: "horizon", seed: "seed", dp_eval_steps: "dp_eval_steps", camera_size: "camera_height" };

/** The bounds of the number fields, from the server's schema of a job request (the
 * options' declarations, `dexdash.spec.EvalSpec`); read once. The camera size keeps its
 * own floor (16 px) and step (even sizes, for H.264). */
async function loadBounds() {
  if (state.jobFields) return;
  const schema = await api("GET", "/openapi.json");
  state.jobFields = schema.components.schemas.JobCreate.properties;
  const form = $("#job-form");
  for (const [input, name] of Object.entries(BOUNDED)) {
    const field = state.jobFields[name] || {};
    if (field.minimum !== undefined && input !== "camera_size") form.elements[input].min = field.minimum;
    if (field.maximum !== undefined) form.elements[input].max = field.maximum;
  }
}

export async function loadForm() {
  const [tasks, checkpoints] = await Promise.all([api("GET", "/api/tasks"), api("GET", "/api/checkpoints"), loadBounds()]);
  state.tasks = tasks;
  const agent = $("#agent-select");
  const current = agent.value;
  agent.replaceChildren(
    ...checkpoints.data.map((c) => el("option", { value: c.agent, text: c.builtin ? `${c.agent} — ${c.description}` : `${c.name} (${c.algo_name}, ${c.env_name})` })),
    el("option", { value: "__upload__", text: "upload a checkpoint…" }),
  );
  if (current) agent.value = current;
  setSweepMode($("#sweep-mode").checked);
  const task = $("#task-select");
  const chosen = task.value;
  task.replaceChildren(
    el("option", { value: "", text: "the checkpoint's" }),
    ...tasks.tasks.map((t) => el("option", { value: t.name, text: t.name, title: t.description })),
  );
  task.value = chosen;
  showTask();
  const boxes = $("#camera-boxes");
  boxes.replaceChildren(...tasks.cameras.map((cam, i) => el("label", { class: "check" }, el("input", { type: "checkbox", name: "camera", value: cam, checked: i === 0 }), cam)));
}

/** Under the task picker: the chosen task's one-sentence description, and the choice of
 * its object sets (`env_kwargs.objects`) where it has more than one (from GET /api/tasks). */
export function showTask() {
  const name = $("#task-select").value;
  const task = state.tasks?.tasks.find((t) => t.name === name);
  $("#task-hint").textContent = task ? task.description : "The task the checkpoint was trained on.";
  const sets = task ? task.object_sets : [];
  const objects = $("#objects-select");
  const chosen = objects.value;
  objects.replaceChildren(...sets.map((s) => el("option", { value: s, text: s })));
  if (sets.includes(chosen)) objects.value = chosen;
  $("#objects-row").hidden = sets.length < 2;
}

/** Sweep mode: the agent list takes several choices (no upload among them), and the
 * form queues a sweep (POST /api/sweeps) in place of a job. */
export function setSweepMode(on) {
  const agent = $("#agent-select");
  const upload = agent.querySelector('option[value="__upload__"]');
  if (on && upload.selected) upload.selected = false;
  upload.hidden = upload.disabled = on;
  agent.multiple = on;
  agent.size = on ? Math.min(8, agent.options.length - 1) : 0;
  $("#upload-row").hidden = on || agent.value !== "__upload__";
  $("#sweep-hint").hidden = !on;
  if (on) $("#robustness-mode").checked = false;
  $("#factors-row").hidden = on || !$("#robustness-mode").checked;
  $("#submit-job").textContent = on ? "Queue sweep" : $("#robustness-mode").checked ? "Queue robustness run" : "Queue job";
}

/** Robustness mode: the form queues a robustness run (POST /api/robustness): the control
 * and each level of the factors given, on the same seeds. */
export function setRobustnessMode(on) {
  if (on && $("#sweep-mode").checked) {
    $("#sweep-mode").checked = false;
    setSweepMode(false);
  }
  $("#factors-row").hidden = !on;
  $("#submit-job").textContent = on ? "Queue robustness run" : "Queue job";
}

function clearErrors() {
  for (const node of $$("#job-form .field-error")) node.textContent = "";
  for (const node of $$("#job-form .invalid")) node.classList.remove("invalid");
}

const FIELD_OF = { agents: "agent", camera_width: "camera_height", workers: "_form", priority: "_form", fps: "_form", video_skip: "_form", real: "env_kwargs" };

function showError(field, message) {
  const name = FIELD_OF[field] || field;
  const slot = $(`#job-form .field-error[data-for="${name}"]`) || $('#job-form .field-error[data-for="_form"]');
  slot.textContent = message;
  const input = $(`#job-form [name="${name}"]`);
  if (input) input.classList.add("invalid");
}

function showApiError(err) {
  const detail = err.body?.detail;
  if (Array.isArray(detail)) {
    // FastAPI's request validation: each error has its field's location.
    for (const d of detail) {
      const field = d.loc?.filter((x) => typeof x === "string" && x !== "body").pop() || "_form";
      showError(field, d.msg);
    }
    return;
  }
  const text = typeof detail === "string" ? detail : err.message;
  const match = text.match(/--([a-z_]+)/) || text.match(/^([a-z_]+)[: ]/);
  showError(match ? match[1] : "_form", text);
}

async function uploadCheckpoint() {
  const file = $("#upload-input").files[0];
  if (!file) {
    showError("upload", "choose a .pth file (or a LeRobot policy .tgz) to upload");
    return null;
  }
  try {
    const record = await api("POST", `/api/checkpoints?name=${encodeURIComponent(file.name)}`, {
      body: file,
      headers: { "Content-Type": "application/octet-stream" },
    });
    await loadForm();
    $("#agent-select").value = record.agent;
    $("#upload-row").hidden = true;
    return record.agent;
  } catch (err) {
    showError("upload", err.message);
    return null;
  }
}

function formBody(agent) {
  const form = $("#job-form");
  const value = (name) => form.elements[name].value.trim();
  const number = (name) => (value(name) === "" ? undefined : Number(value(name)));
  const size = number("camera_size");
  const body = {
    agent,
    env: value("env") || undefined,
    n_rollouts: number("n_rollouts"),
    horizon: number("horizon"),
    seed: number("seed"),
    camera_names: $$('#camera-boxes input:checked').map((i) => i.value),
    video: form.elements.video.checked,
    dataset_obs: form.elements.dataset_obs.checked,
    dp_eval_steps: number("dp_eval_steps"),
    camera_height: size,
    camera_width: size,
  };
  const envKwargs = {};
  if (form.elements.real.checked) envKwargs.real = true;
  if (!$("#objects-row").hidden) envKwargs.objects = value("objects");
  if (Object.keys(envKwargs).length) body.env_kwargs = envKwargs;
  return Object.fromEntries(Object.entries(body).filter(([, v]) => v !== undefined));
}

export async function submitJob(event) {
  event.preventDefault();
  clearErrors();
  if ($("#sweep-mode").checked) {
    const agents = [...$("#agent-select").selectedOptions].map((o) => o.value);
    if (agents.length < 2) {
      showError("agent", `a sweep runs two or more agents; ${agents.length} chosen`);
      return;
    }
    const { agent: _, ...body } = formBody(agents[0]);
    await createSweep({ ...body, agents });
    return;
  }
  let agent = $("#agent-select").value;
  if (agent === "__upload__") {
    agent = await uploadCheckpoint();
    if (!agent) return;
  }
  if ($("#robustness-mode").checked) {
    await createRobustness({ ...formBody(agent), factors: parseFactors($("#factors-input").value) });
    return;
  }
  await createJob(formBody(agent));
}

export async function createJob(body) {
  try {
    const job = await api("POST", "/api/jobs", { json: body });
    state.jobs.set(job.id, job);
    state.order = [job.id, ...state.order.filter((id) => id !== job.id)];
    $("#demo-offer").hidden = true;
    await selectJob(job.id);
    return job;
  } catch (err) {
    showApiError(err);
    return null;
  }
}

async function createSweep(body) {
  try {
    const sweep = await api("POST", "/api/sweeps", { json: body });
    $("#demo-offer").hidden = true;
    await loadSweeps();
    await showSweep(sweep.id);
    return sweep;
  } catch (err) {
    showApiError(err);
    return null;
  }
}

async function createRobustness(body) {
  try {
    const run = await api("POST", "/api/robustness", { json: body });
    $("#demo-offer").hidden = true;
    await loadRobustness();
    await showRobustness(run.id);
    return run;
  } catch (err) {
    showApiError(err);
    return null;
  }
}
