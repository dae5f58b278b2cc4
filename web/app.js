// The dexdash dashboard: jobs, results, videos, the live viewer and the operator panel.
// Plain ES module, no build step: everything it needs is served by the dexdash server.
// State comes from the JSON API; changes arrive over /api/events (server-sent events).

const $ = (sel, root = document) => root.querySelector(sel);
const $$ = (sel, root = document) => [...root.querySelectorAll(sel)];

const FINAL = new Set(["completed", "failed", "cancelled"]);
const state = {
  jobs: new Map(), // id -> job (as GET /api/jobs returns it; events update status/progress)
  order: [], // job ids, newest first
  selected: null,
  episodes: [],
  prompt: null, // GET /api/jobs/{id}/prompt of the selected job
  promptNote: "",
  promptRequests: 0, // GET .../prompt requests sent: only the newest one's answer is shown
  compare: new Set(),
  tasks: null,
  viewer: null,
  shownVideo: null,
  token: localStorage.getItem("dexdash-token") || "",
};

// --- the API ---------------------------------------------------------------------------

class ApiError extends Error {
  constructor(status, body) {
    super(typeof body?.detail === "string" ? body.detail : `HTTP ${status}`);
    this.status = status;
    this.body = body;
  }
}

let tokenAsk = null;

function askToken() {
  // One dialog at a time; every request waiting for a token gets the same answer.
  if (tokenAsk) return tokenAsk;
  tokenAsk = new Promise((resolve) => {
    const dialog = $("#token-dialog");
    const input = $("#token-input");
    input.value = "";
    const done = (value) => {
      dialog.close();
      tokenAsk = null;
      resolve(value);
    };
    $("#token-ok").onclick = (e) => {
      e.preventDefault();
      done(input.value.trim());
    };
    $("#token-cancel").onclick = () => done(null);
    dialog.showModal();
    input.focus();
  });
  return tokenAsk;
}

async function api(method, path, { json, body, headers = {} } = {}) {
  for (let attempt = 0; attempt < 3; attempt++) {
    const h = { ...headers };
    if (state.token) h.Authorization = `Bearer ${state.token}`;
    let payload = body;
    if (json !== undefined) {
      h["Content-Type"] = "application/json";
      payload = JSON.stringify(json);
    }
    const response = await fetch(path, { method, headers: h, body: payload });
    if (response.status === 401 && method !== "GET") {
      const token = await askToken();
      if (!token) throw new ApiError(401, { detail: "a token is needed for changes" });
      state.token = token;
      localStorage.setItem("dexdash-token", token);
      $("#token-button").hidden = false;
      continue;
    }
    const text = await response.text();
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch {
      data = { detail: text };
    }
    if (!response.ok) throw new ApiError(response.status, data);
    return data;
  }
  throw new ApiError(401, { detail: "the token was refused" });
}

// --- small helpers ---------------------------------------------------------------------

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") node.className = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else if (key === "text") node.textContent = value;
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

const pct = (x) => (x === null || x === undefined ? "–" : `${(100 * x).toFixed(0)}%`);
const interval = (ci) => (ci ? `${pct(ci[0])}–${pct(ci[1])}` : "");

function agentName(job) {
  const name = job.spec.agent_name || job.spec.agent || "";
  return name.startsWith("upload:") ? name.slice(7).replace(/^[0-9a-f]{12}_/, "") : name;
}

function debounce(fn, ms) {
  let timer = null;
  return (...args) => {
    clearTimeout(timer);
    timer = setTimeout(() => fn(...args), ms);
  };
}

function rateBar(rate, ci) {
  // The success rate as a dot on a 0-100% scale, with its 95% interval as a band.
  const bar = el("span", { class: "ci-bar", title: `${pct(rate)} (95% interval ${interval(ci)})` });
  if (ci) {
    bar.append(el("span", { class: "ci-band", style: `left:${ci[0] * 100}%;width:${(ci[1] - ci[0]) * 100}%` }));
  }
  if (rate !== null && rate !== undefined) {
    bar.append(el("span", { class: "ci-dot", style: `left:${rate * 100}%` }));
  }
  return bar;
}

// --- the jobs list ---------------------------------------------------------------------

async function loadJobs() {
  const data = await api("GET", "/api/jobs?limit=200");
  state.order = data.data.map((j) => j.id);
  state.jobs = new Map(data.data.map((j) => [j.id, j]));
  renderJobs();
}

function progressCell(job) {
  const p = job.progress;
  const width = p.n_episodes ? (100 * p.finished) / p.n_episodes : 0;
  return el(
    "div",
    { class: "progress" },
    el("div", { style: `width:${width}%` }),
    el("span", { text: `${p.finished}/${p.n_episodes}` }),
  );
}

function jobSuccess(job) {
  const p = job.progress;
  if (!p.completed) return "–";
  const rate = p.successes / p.completed;
  return `${pct(rate)}`;
}

function renderJobs() {
  const body = $("#jobs-table tbody");
  body.replaceChildren();
  for (const id of state.order) {
    const job = state.jobs.get(id);
    if (!job) continue;
    const row = el(
      "tr",
      {
        "data-job": id,
        class: [id === state.selected ? "selected" : "", job.status === "awaiting_operator" ? "waiting" : ""].join(" "),
        onclick: (e) => {
          if (e.target.closest("input,button")) return;
          selectJob(id);
        },
      },
      el("td", {}, el("input", {
        type: "checkbox",
        class: "compare-box",
        title: "compare",
        checked: state.compare.has(id),
        onchange: (e) => {
          if (e.target.checked) state.compare.add(id);
          else state.compare.delete(id);
          $("#compare-button").disabled = state.compare.size < 2;
        },
      })),
      el("td", { class: "mono" }, id, job.real ? el("span", { class: "tag", text: "robot" }) : null),
      el("td", { class: "agent", title: job.spec.agent_name || job.spec.agent }, agentName(job),
        el("span", { class: "muted small", text: ` ${job.spec.env_args?.env_name || ""}` })),
      el("td", {}, el("span", { class: `badge ${job.status}`, text: job.status === "awaiting_operator" ? "operator" : job.status, title: job.status.replace("_", " ") })),
      el("td", {}, progressCell(job)),
      el("td", { class: "num" }, jobSuccess(job)),
      el("td", {}, FINAL.has(job.status) ? null : el("button", {
        type: "button",
        class: "small danger",
        text: "cancel",
        onclick: () => cancelJob(id),
      })),
    );
    body.append(row);
  }
  $("#jobs-empty").hidden = state.order.length > 0;
  $("#compare-button").disabled = state.compare.size < 2;
  renderBanner();
}

function renderBanner() {
  // A job waiting for its operator is unmistakable even when another job is shown.
  const waiting = state.order.filter((id) => state.jobs.get(id)?.status === "awaiting_operator" && id !== state.selected);
  const banner = $("#operator-banner");
  banner.replaceChildren();
  banner.hidden = waiting.length === 0;
  for (const id of waiting) {
    banner.append(el("span", {}, `Job ${id} waits for its operator `,
      el("button", { type: "button", class: "primary small", text: "open", onclick: () => selectJob(id) })));
  }
}

async function cancelJob(id) {
  try {
    await api("DELETE", `/api/jobs/${id}`);
  } catch (err) {
    alert(err.message);
  }
  await refreshJob(id);
}

async function refreshJob(id) {
  try {
    const job = await api("GET", `/api/jobs/${id}`);
    if (!state.jobs.has(id)) state.order.unshift(id);
    state.jobs.set(id, job);
    renderJobs();
    if (id === state.selected) renderDetail(job);
  } catch (err) {
    if (err.status !== 404) throw err;
  }
}

// --- one job ---------------------------------------------------------------------------

async function selectJob(id) {
  state.selected = id;
  state.shownVideo = null;
  state.promptNote = "";
  $("#compare-view").hidden = true;
  $("#video-box").hidden = true;
  renderJobs();
  await Promise.all([refreshJob(id), loadEpisodes(), loadPrompt(), loadArtifacts()]);
  showViewer();
}

function renderDetail(job) {
  $("#placeholder").hidden = true;
  $("#job-detail").hidden = false;
  $("#detail-id").textContent = job.id;
  const badge = $("#detail-status");
  badge.className = `badge ${job.status}`;
  badge.textContent = job.status.replace("_", " ");
  $("#detail-cancel").hidden = FINAL.has(job.status);
  const spec = job.spec;
  const parts = [
    ["agent", spec.agent_name || spec.agent],
    ["task", spec.env_args?.env_name],
    ["episodes", job.n_episodes],
    ["horizon", spec.horizon],
    ["seed", spec.seed],
    ["denoising steps", spec.dp_eval_steps],
    ["real robot", job.real ? "yes" : null],
  ];
  $("#detail-spec").replaceChildren(...parts.filter(([, v]) => v !== null && v !== undefined).map(([k, v]) => el("span", {}, el("b", { text: `${k} ` }), String(v))));
  const p = job.progress;
  $("#detail-progress-bar").style.width = `${p.n_episodes ? (100 * p.finished) / p.n_episodes : 0}%`;
  $("#detail-progress-text").textContent = `${p.finished} of ${p.n_episodes} finished · ${p.running} running · ${p.queued} queued` + (p.failed ? ` · ${p.failed} failed` : "");
  const rate = $("#detail-rate");
  rate.replaceChildren();
  if (job.success_rate !== null && job.success_rate !== undefined) {
    rate.append(
      el("span", { class: "rate-value", text: pct(job.success_rate) }),
      el("span", { class: "rate-text", text: ` success (${p.successes}/${p.completed}) · 95% interval ${interval(job.success_rate_ci95)}` }),
      rateBar(job.success_rate, job.success_rate_ci95),
    );
  } else {
    rate.append(el("span", { class: "muted", text: "no episode completed yet" }));
  }
  const error = $("#detail-error");
  error.hidden = !job.error;
  error.textContent = job.error || "";
}

async function loadEpisodes() {
  const id = state.selected;
  if (!id) return;
  const data = await api("GET", `/api/jobs/${id}/episodes`);
  if (id !== state.selected) return;
  state.episodes = data.data;
  renderEpisodes();
  followRunning();
}

function labelCell(episode) {
  if (episode.status !== "completed") return el("span", { class: "muted", text: episode.status });
  const history = episode.label_history || [];
  const verdict = episode.verdict;
  const cell = el("span", { class: verdict ? "yes" : "no", text: verdict ? "✓ success" : "✗ failure" });
  return cell;
}

function sourceCell(episode) {
  if (episode.status !== "completed") return "";
  const history = episode.label_history || [];
  const last = history[history.length - 1];
  const first = history[0];
  const title = history.map((c) => `${c.label ? "success" : "failure"} by ${c.by} (${c.source}) at ${new Date(c.at * 1000).toLocaleString()}`).join("\n");
  const text = [episode.label_source];
  if (history.length > 1 && first && first.source === "auto") {
    text.push(`(auto: ${first.label ? "✓" : "✗"})`);
  }
  if (last && last.source === "operator") text.push(`by ${last.by}`);
  return el("span", { title, class: "small", text: text.join(" ") });
}

function renderEpisodes() {
  const body = $("#episodes-table tbody");
  body.replaceChildren();
  const job = state.jobs.get(state.selected);
  for (const e of state.episodes) {
    const stats = e.stats || {};
    const actions = el("td", { class: "actions" });
    if (e.artifacts.video) {
      actions.append(el("button", { type: "button", class: "small", text: "▶ video", onclick: () => playVideo(e) }));
    }
    if (state.viewer && e.status === "running") {
      actions.append(el("button", { type: "button", class: "small", text: "watch", onclick: () => viewerShow(e) }));
    }
    if (state.viewer && e.artifacts.hdf5) {
      actions.append(el("button", { type: "button", class: "small", text: "replay", onclick: () => viewerShow(e) }));
    }
    if (e.status === "completed") {
      const next = !e.verdict;
      actions.append(el("button", {
        type: "button",
        class: "small",
        title: "correct the label (the automatic one is kept)",
        text: next ? "mark ✓" : "mark ✗",
        onclick: () => relabel(e, next),
      }));
    }
    const error = e.error || stats.error;
    body.append(el(
      "tr",
      { "data-index": e.index, class: e.index === state.shownVideo ? "selected" : "" },
      el("td", { class: "num", text: e.index }),
      el("td", { class: "mono small", text: e.seed }),
      el("td", {}, labelCell(e)),
      el("td", {}, sourceCell(e)),
      el("td", { class: "num", text: stats.steps ?? "" }),
      el("td", { class: "num", text: stats.seconds !== undefined ? stats.seconds.toFixed(1) : "" }),
      el("td", { class: "error-cell", title: error || "", text: error ? error.trim().split("\n").pop() : "" }),
      actions,
    ));
  }
  if (job) renderDetail(job);
}

async function relabel(episode, success) {
  try {
    await api("POST", `/api/jobs/${state.selected}/operator`, { json: { action: "label", episode: episode.index, success } });
  } catch (err) {
    alert(err.message);
  }
  await Promise.all([loadEpisodes(), refreshJob(state.selected)]);
}

function playVideo(episode) {
  const player = $("#video-player");
  state.shownVideo = episode.index;
  $("#video-box").hidden = false;
  $("#video-index").textContent = episode.index;
  player.src = `/api/jobs/${state.selected}/artifacts/${episode.artifacts.video}`;
  player.play().catch(() => {});
  renderEpisodes();
}

async function loadArtifacts() {
  const id = state.selected;
  const data = await api("GET", `/api/jobs/${id}/artifacts`);
  if (id !== state.selected) return;
  const box = $("#downloads");
  box.replaceChildren();
  const groups = { "stats.json": [], hdf5: [], videos: [], errors: [] };
  for (const file of data.data) {
    if (file.name === "stats.json") groups["stats.json"].push(file);
    else if (file.name.startsWith("episodes/")) groups.hdf5.push(file);
    else if (file.name.startsWith("videos/")) groups.videos.push(file);
    else if (file.name.startsWith("errors/")) groups.errors.push(file);
  }
  const link = (file, text) => el("a", { href: `/api/jobs/${id}/artifacts/${file.name}`, download: file.name.split("/").pop(), text: text || file.name.split("/").pop() });
  if (groups["stats.json"].length) box.append(el("span", {}, "Download: ", link(groups["stats.json"][0], "stats.json")));
  for (const [name, files] of [["HDF5", groups.hdf5], ["videos", groups.videos], ["error files", groups.errors]]) {
    if (!files.length) continue;
    const details = el("details", { class: "download-group" }, el("summary", { text: `${name} (${files.length})` }));
    for (const f of files) details.append(link(f));
    box.append(details);
  }
}

// --- the operator panel ----------------------------------------------------------------

async function loadPrompt() {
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
  const real = job?.real || (data && (prompt || stop));
  panel.hidden = !real || (job && FINAL.has(job.status) && !prompt);
  if (panel.hidden) return;
  $("#operator-job").textContent = job ? job.id : "";
  const message = $("#operator-message");
  const buttons = $("#operator-buttons");
  buttons.replaceChildren();
  panel.dataset.kind = prompt?.kind || (stop ? "stop" : "idle");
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
  } else if (job && job.status === "running") {
    message.textContent = "Episode running…";
  } else {
    message.textContent = job && FINAL.has(job.status) ? `Job ${job.status}.` : "Waiting for the worker…";
  }
  $("#operator-note").textContent = state.promptNote;
  const robot = job?.spec?.env_args?.env_kwargs?.robot;
  $("#estop-row").hidden = !robot || FINAL.has(job.status);
}

function robotOf(id) {
  return state.jobs.get(id)?.spec?.env_args?.env_kwargs?.robot;
}

async function robotCall(path, text) {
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
    await api("POST", `/api/jobs/${job}/operator`, { json: { ...choice, prompt_id: prompt.id } });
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

// --- the viewer ------------------------------------------------------------------------

async function loadViewer() {
  try {
    const viewer = await api("GET", "/api/viewer");
    state.viewer = viewer.enabled ? viewer : null;
  } catch {
    state.viewer = null;
  }
}

function viewerUrl() {
  // The viewer listens on its own port of the host this page came from.
  if (!state.viewer) return null;
  return `${location.protocol}//${location.hostname}:${state.viewer.port}/`;
}

function showViewer() {
  const box = $("#viewer-box");
  const url = viewerUrl();
  box.hidden = !url || !state.selected;
  if (!url) return;
  const frame = $("#viewer-frame");
  if (frame.getAttribute("src") !== url) frame.src = url;
  $("#viewer-link").href = url;
}

async function viewerShow(episode, { quiet = false } = {}) {
  try {
    const target = await api("POST", "/api/viewer/show", { json: { job_id: state.selected, episode_index: episode.index } });
    $("#viewer-showing").textContent = `${target.kind} · episode ${target.episode_index}`;
    return true;
  } catch (err) {
    if (!quiet) alert(err.message);
    return false;
  }
}

let followTimer = null;

async function followRunning() {
  // The embedded viewer follows the selected job's running episode. A claimed episode may
  // not have sent its first frame yet (a real robot waits for "ready"): try again shortly.
  clearTimeout(followTimer);
  const running = state.episodes.find((e) => e.status === "running");
  if (!state.viewer || !running) return;
  const key = `${state.selected}/${running.index}`;
  if (state.followed === key) return;
  if (await viewerShow(running, { quiet: true })) state.followed = key;
  else followTimer = setTimeout(followRunning, 1000);
}

// --- compare ---------------------------------------------------------------------------

async function showCompare() {
  const ids = [...state.compare];
  const query = ids.map((id) => `job=${encodeURIComponent(id)}`).join("&");
  const data = await api("GET", `/api/compare?${query}`);
  $("#compare-view").hidden = false;
  $("#job-detail").hidden = true;
  $("#placeholder").hidden = true;
  $("#operator-panel").hidden = true;
  const body = $("#compare-table tbody");
  body.replaceChildren(...data.jobs.map((j) => el(
    "tr",
    {},
    el("td", { class: "mono", text: j.id }),
    el("td", { class: "agent", text: j.agent.replace(/^upload:[0-9a-f]{12}_/, "") }),
    el("td", { text: j.env_name || "" }),
    el("td", { class: "num", text: j.dp_eval_steps ?? "" }),
    el("td", { class: "num", text: `${j.successes}/${j.n}` }),
    el("td", {}, `${pct(j.success_rate)} `, el("span", { class: "muted small", text: interval(j.ci95) })),
    el("td", {}, rateBar(j.success_rate, j.ci95)),
  )));
  const pairs = $("#pairs-table tbody");
  pairs.replaceChildren(...data.pairs.map((p) => el(
    "tr",
    {},
    el("td", { class: "mono", text: `${p.a} vs ${p.b}` }),
    el("td", { class: "num", text: p.p_value < 0.001 ? p.p_value.toExponential(1) : p.p_value.toFixed(3) }),
    el("td", { class: p.significant ? "yes" : "muted", text: p.significant ? "significant" : "not significant" }),
  )));
  $("#compare-note").textContent = `Two-proportion z-test, two-sided; significant below ${data.alpha_bonferroni.toPrecision(2)}` + (data.pairs.length > 1 ? ` (${data.alpha} split over ${data.pairs.length} pairs, Bonferroni).` : ".");
}

// --- the new-job form ------------------------------------------------------------------

async function loadForm() {
  const [tasks, checkpoints] = await Promise.all([api("GET", "/api/tasks"), api("GET", "/api/checkpoints")]);
  state.tasks = tasks;
  const agent = $("#agent-select");
  const current = agent.value;
  agent.replaceChildren(
    ...checkpoints.data.map((c) => el("option", { value: c.agent, text: c.builtin ? `${c.agent} — ${c.description}` : `${c.name} (${c.algo_name}, ${c.env_name})` })),
    el("option", { value: "__upload__", text: "upload a checkpoint…" }),
  );
  if (current) agent.value = current;
  const task = $("#task-select");
  task.replaceChildren(el("option", { value: "", text: "the checkpoint's" }), ...tasks.tasks.map((t) => el("option", { value: t.name, text: t.name })));
  const boxes = $("#camera-boxes");
  boxes.replaceChildren(...tasks.cameras.map((cam, i) => el("label", { class: "check" }, el("input", { type: "checkbox", name: "camera", value: cam, checked: i === 0 }), cam)));
}

function clearErrors() {
  for (const node of $$("#job-form .field-error")) node.textContent = "";
  for (const node of $$("#job-form .invalid")) node.classList.remove("invalid");
}

const FIELD_OF = { camera_width: "camera_height", workers: "_form", priority: "_form", fps: "_form", video_skip: "_form", real: "env_kwargs" };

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
    showError("upload", "choose a .pth file to upload");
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
  if (form.elements.real.checked) body.env_kwargs = { real: true };
  return Object.fromEntries(Object.entries(body).filter(([, v]) => v !== undefined));
}

async function submitJob(event) {
  event.preventDefault();
  clearErrors();
  let agent = $("#agent-select").value;
  if (agent === "__upload__") {
    agent = await uploadCheckpoint();
    if (!agent) return;
  }
  await createJob(formBody(agent));
}

async function createJob(body) {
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

// --- live updates ----------------------------------------------------------------------

const refreshSelected = debounce(() => {
  if (!state.selected) return;
  loadEpisodes();
  loadArtifacts();
}, 150);

function connectEvents() {
  const source = new EventSource("/api/events");
  const status = $("#server-status");
  source.onopen = async () => {
    status.textContent = "live";
    status.className = "server-status live";
    // Anything missed while disconnected: read the present state again.
    await loadJobs();
    if (state.selected) selectJob(state.selected);
  };
  source.onerror = () => {
    status.textContent = "reconnecting…";
    status.className = "server-status down";
  };
  source.addEventListener("job", (e) => {
    const data = JSON.parse(e.data);
    const job = state.jobs.get(data.id);
    if (!job) {
      refreshJob(data.id);
      return;
    }
    job.status = data.status;
    job.error = data.error;
    job.progress = data.progress;
    renderJobs();
    if (data.id === state.selected) {
      refreshJob(data.id);
      if (job.real) loadPrompt(); // only real-robot jobs ask their operator anything
      refreshSelected();
    }
  });
  source.addEventListener("episode", (e) => {
    const data = JSON.parse(e.data);
    if (data.job_id === state.selected) refreshSelected();
  });
  source.addEventListener("prompt", (e) => {
    const data = JSON.parse(e.data);
    if (data.job_id === state.selected) loadPrompt();
    else refreshJob(data.job_id);
  });
}

// --- start -----------------------------------------------------------------------------

async function start() {
  $("#job-form").addEventListener("submit", submitJob);
  $("#agent-select").addEventListener("change", (e) => {
    $("#upload-row").hidden = e.target.value !== "__upload__";
  });
  $("#detail-cancel").addEventListener("click", () => state.selected && cancelJob(state.selected));
  $("#estop-button").addEventListener("click", () => robotOf(state.selected) && robotCall("estop", ""));
  $("#estop-release").addEventListener("click", () => robotOf(state.selected) && robotCall("estop/release", "e-stop released"));
  $("#compare-button").addEventListener("click", showCompare);
  $("#compare-close").addEventListener("click", () => {
    $("#compare-view").hidden = true;
    if (state.selected) selectJob(state.selected);
    else $("#placeholder").hidden = false;
  });
  $("#token-button").hidden = !state.token;
  $("#token-button").addEventListener("click", async () => {
    const token = await askToken();
    if (token !== null) {
      state.token = token;
      localStorage.setItem("dexdash-token", token);
    }
  });
  const [health, demo] = await Promise.all([api("GET", "/api/health"), api("GET", "/api/demo"), loadForm(), loadViewer()]);
  $("#server-status").textContent = `${health.workers.length} workers · ${health.backend}`;
  if (demo.offer) {
    $("#demo-offer").hidden = false;
    $("#demo-run").onclick = () => createJob(demo.job);
  }
  await loadJobs();
  const wanted = new URLSearchParams(location.search).get("job");
  if (wanted && state.jobs.has(wanted)) await selectJob(wanted);
  connectEvents();
}

start().catch((err) => {
  $("#server-status").textContent = `error: ${err.message}`;
  $("#server-status").className = "server-status down";
});
