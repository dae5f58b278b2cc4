// The operator's view (/operator, /operator/<job_id>): for a phone or tablet by the robot.
// The pending prompt first and large, the e-stop always on screen, the episode count and
// the success rate, the live 3D scene below; it follows the job over /api/events as the
// dashboard does (the first answer wins; a reload shows the prompt again).

import { api, setupTokenButton } from "./api.js";
import { $, debounce, el, showRate } from "./dom.js";
import { followHealth } from "./health.js";
import { renderTagBreakdown } from "./label.js";
import { loadPrompt, robotCall, robotOf, setupSoundToggle } from "./operator.js";
import { FINAL, state } from "./state.js";
import { followRunning, loadViewer, showViewer } from "./viewer.js";

function episodeLine(job) {
  const p = job.progress;
  if (FINAL.has(job.status)) return `Job ${job.status}: ${p.finished} of ${p.n_episodes} episodes finished`;
  const current = Math.min(p.finished + 1, p.n_episodes);
  return `Episode ${current} of ${p.n_episodes} · ${p.finished} finished`;
}

async function pickJob() {
  // Without a job in the URL: the real-robot job that waits for its operator, else one that
  // runs, else none; the other real-robot jobs are listed to switch to.
  const jobs = (await api("GET", "/api/jobs?limit=100")).data.filter((j) => j.real);
  const active = jobs.filter((j) => !FINAL.has(j.status));
  const job = active.find((j) => j.status === "awaiting_operator") || active[0] || null;
  $("#op-jobs").replaceChildren(
    ...active.filter((j) => j !== job).map((j) => el("a", { class: "op-job", href: `/operator/${j.id}`, text: `job ${j.id} (${j.status.replace("_", " ")})` })),
  );
  if (!job) {
    // A duel at the robot hides its jobs from the list: its own page drives it.
    const duels = (await api("GET", "/api/duels?limit=20")).data.filter((d) => d.blind);
    $("#op-jobs").append(...duels.map((d) => el("a", { class: "op-job", href: `/duel/${d.id}`, text: `duel ${d.id} at the robot (${d.status.replace("_", " ")})` })));
    $("#operator-message").textContent = duels.length ? "A duel runs at the robot: open its page below." : "No real-robot job is running. Start one from the dashboard.";
    return;
  }
  state.selected = job.id;
  history.replaceState(null, "", `/operator/${job.id}`);
}

async function refresh() {
  if (!state.selected) await pickJob();
  const id = state.selected;
  if (!id) return;
  const job = await api("GET", `/api/jobs/${id}`);
  state.jobs.set(id, job);
  $("#op-episodes").textContent = episodeLine(job);
  showRate($("#detail-rate"), job);
  renderTagBreakdown($("#detail-tags"), job);
  await loadPrompt();
  state.episodes = (await api("GET", `/api/jobs/${id}/episodes`)).data;
  showViewer();
  followRunning();
}

const refreshSoon = debounce(refresh, 100);

function connectEvents() {
  const source = new EventSource("/api/events");
  const status = $("#server-status");
  source.onopen = () => {
    status.textContent = "live";
    status.className = "server-status live";
    refreshSoon(); // anything missed while disconnected
  };
  source.onerror = () => {
    status.textContent = "reconnecting…";
    status.className = "server-status down";
  };
  for (const kind of ["job", "episode", "prompt"]) {
    source.addEventListener(kind, (e) => {
      const data = JSON.parse(e.data);
      const id = kind === "job" ? data.id : data.job_id;
      if (!state.selected || id === state.selected) refreshSoon();
    });
  }
}

async function start() {
  state.selected = location.pathname.split("/")[2] || null;
  setupSoundToggle();
  $("#estop-button").addEventListener("click", () => robotOf(state.selected) && robotCall("estop", ""));
  $("#estop-release").addEventListener("click", () => robotOf(state.selected) && robotCall("estop/release", "e-stop released"));
  setupTokenButton();
  const [health] = await Promise.all([api("GET", "/api/health"), loadViewer()]);
  followHealth(health, refreshSoon);
  await refresh();
  connectEvents();
}

start().catch((err) => {
  $("#server-status").textContent = `error: ${err.message}`;
  $("#server-status").className = "server-status down";
});
