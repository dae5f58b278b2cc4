// The dexdash dashboard: jobs, results, videos, the live viewer and the operator panel.
// Plain ES modules, no build step: everything it needs is served by the dexdash server.
// State comes from the JSON API; changes arrive over /api/events (server-sent events).

import { api, askToken } from "./api.js";
import { showCompare } from "./compare.js";
import { $, debounce } from "./dom.js";
import { createJob, loadForm, submitJob } from "./form.js";
import { cancelJob, loadArtifacts, loadEpisodes, loadJobs, refreshJob, renderJobs, selectJob } from "./jobs.js";
import { loadPrompt, robotCall, robotOf } from "./operator.js";
import { state } from "./state.js";
import { loadViewer } from "./viewer.js";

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
// What is wrong with the server (a full disk, a read-only start, a stalled supervisor), in
// a banner above everything; read from /api/health now and every few seconds.
const HEALTH_POLL_MS = 5000;
const SERVER_TROUBLE = {
  disk_full: (h) => `The server's disk is full: ${h.disk.reason}. No episode starts and new jobs are refused until space is freed; work resumes by itself.`,
  read_only: (h) => `${h.read_only}. Past jobs and their files can be read; new work is refused until space is freed.`,
  supervisor_stalled: (h) => `The worker supervisor has not answered for ${Math.round(h.supervisor.heartbeat_age_s ?? 0)} s: episodes may not be started or retried.`,
};

let shownStatus = null;

function showHealth(health) {
  if (shownStatus !== null && health.status !== shownStatus && state.selected) refreshJob(state.selected); // its "waiting" changed too
  shownStatus = health.status;
  const banner = $("#server-banner");
  const say = SERVER_TROUBLE[health.status];
  banner.hidden = !say && health.status === "ok";
  banner.textContent = say ? say(health) : health.status === "ok" ? "" : `Server status: ${health.status}`;
}

async function pollHealth() {
  try {
    showHealth(await api("GET", "/api/health"));
  } catch {
    // the event stream's status shows a server that is down
  }
  setTimeout(pollHealth, HEALTH_POLL_MS);
}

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
  showHealth(health);
  setTimeout(pollHealth, HEALTH_POLL_MS);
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
