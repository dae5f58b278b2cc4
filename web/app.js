// The dexdash dashboard: jobs, results, videos, the live viewer and the operator panel.
// Plain ES modules, no build step: everything it needs is served by the dexdash server.
// State comes from the JSON API; changes arrive over /api/events (server-sent events).

import { api, setupTokenButton } from "./api.js";
import { followHealth } from "./health.js";
import { showCompare } from "./compare.js";
import { showLeaderboard } from "./leaderboard.js";
import { loadRobustness, robustnessJobChanged, showRobustness } from "./robustness.js";
import { loadSweeps, showSweep, sweepJobChanged } from "./sweeps.js";
import { showView } from "./views.js";
import { $, debounce } from "./dom.js";
import { createJob, loadForm, setRobustnessMode, setSweepMode, showTask, submitJob } from "./form.js";
import { cancelJob, loadArtifacts, loadEpisodes, loadJobs, refreshJob, renderJobs, selectJob } from "./jobs.js";
import { loadPrompt, robotCall, robotOf, setupSoundToggle } from "./operator.js";
import { state } from "./state.js";
import { loadViewer } from "./viewer.js";
import { setupVision } from "./vision.js";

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
    if (state.selected && state.view === "job") selectJob(state.selected);
  };
  source.onerror = () => {
    status.textContent = "reconnecting…";
    status.className = "server-status down";
  };
  source.addEventListener("job", (e) => {
    const data = JSON.parse(e.data);
    sweepJobChanged(data.id);
    robustnessJobChanged(data.id);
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
async function start() {
  setupSoundToggle();
  setupVision();
  $("#job-form").addEventListener("submit", submitJob);
  $("#agent-select").addEventListener("change", (e) => {
    $("#upload-row").hidden = e.target.multiple || e.target.value !== "__upload__";
  });
  $("#sweep-mode").addEventListener("change", (e) => setSweepMode(e.target.checked));
  $("#robustness-mode").addEventListener("change", (e) => setRobustnessMode(e.target.checked));
  $("#task-select").addEventListener("change", showTask);
  $("#detail-cancel").addEventListener("click", () => state.selected && cancelJob(state.selected));
  $("#estop-button").addEventListener("click", () => robotOf(state.selected) && robotCall("estop", ""));
  $("#estop-release").addEventListener("click", () => robotOf(state.selected) && robotCall("estop/release", "e-stop released"));
  $("#compare-button").addEventListener("click", showCompare);
  const closeView = () => {
    showView("job");
    if (state.selected && state.view === "job") selectJob(state.selected);
  };
  for (const button of ["#compare-close", "#sweep-close", "#robustness-close", "#leaderboard-close"]) $(button).addEventListener("click", closeView);
  $("#leaderboard-button").addEventListener("click", () => showLeaderboard());
  $("#leaderboard-task").addEventListener("change", (e) => showLeaderboard(e.target.value));
  setupTokenButton();
  const [health, demo] = await Promise.all([api("GET", "/api/health"), api("GET", "/api/demo"), loadForm(), loadViewer()]);
  $("#server-status").textContent = `${health.workers.length} workers · ${health.backend}`;
  followHealth(health, () => state.selected && refreshJob(state.selected)); // its "waiting" too
  if (demo.offer) {
    $("#demo-offer").hidden = false;
    $("#demo-run").onclick = () => createJob(demo.job);
  }
  await Promise.all([loadJobs(), loadSweeps(), loadRobustness()]);
  // A link may name what to show: ?job=ID, ?sweep=ID, ?robustness=ID or ?leaderboard=TASK.
  const query = new URLSearchParams(location.search);
  const wanted = query.get("job");
  if (wanted && state.jobs.has(wanted)) await selectJob(wanted);
  else if (query.get("sweep")) await showSweep(query.get("sweep"));
  else if (query.get("robustness")) await showRobustness(query.get("robustness"));
  else if (query.get("leaderboard")) await showLeaderboard(query.get("leaderboard"));
  connectEvents();
}

start().catch((err) => {
  $("#server-status").textContent = `error: ${err.message}`;
  $("#server-status").className = "server-status down";
});
