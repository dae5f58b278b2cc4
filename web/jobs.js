// The jobs list, one job's detail, its episodes, videos and files.

import { api } from "./api.js";
import { $, agentName, el, pct, showRate } from "./dom.js";
import { labelDetailsText, renderTagBreakdown } from "./label.js";
import { loadPrompt } from "./operator.js";
import { FINAL, state } from "./state.js";
import { followRunning, showViewer, viewerShow } from "./viewer.js";
import { followVision, jobHasVision, resetVision, showVision } from "./vision.js";
import { renderJobPlots, timingText } from "./jobplots.js";
import { showView } from "./views.js";

export async function loadJobs() {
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

export function renderJobs() {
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
        "aria-label": `compare job ${id}`,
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
  $("#leaderboard-button").disabled = !state.order.some((id) => state.jobs.get(id)?.spec.env_args?.env_name);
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
      el("button", { type: "button", class: "primary small", text: "open", onclick: () => selectJob(id) }),
      " ",
      el("a", { href: `/operator/${id}`, text: "operator view" })));
  }
}

export async function cancelJob(id) {
  try {
    await api("DELETE", `/api/jobs/${id}`);
  } catch (err) {
    alert(err.message);
  }
  await refreshJob(id);
}

export async function refreshJob(id) {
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
export async function selectJob(id) {
  state.selected = id;
  state.shownVideo = null;
  state.promptNote = "";
  showView("job");
  $("#video-box").hidden = true;
  resetVision();
  renderJobs();
  await Promise.all([refreshJob(id), loadEpisodes(), loadPrompt(), loadArtifacts()]);
  showViewer();
}

function renderDetail(job) {
  if (state.view !== "job") return; // another view is open: selecting the job shows it again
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
    ["timing", timingText(spec.timing) || null],
    ["stalled steps per episode", job.stats?.Stalled_Steps?.toFixed(1)],
    ["perturbation", perturbation(spec.env_args?.env_kwargs?.perturb)],
    ["real robot", job.real ? "yes" : null],
  ];
  $("#detail-spec").replaceChildren(...parts.filter(([, v]) => v !== null && v !== undefined).map(([k, v]) => el("span", {}, el("b", { text: `${k} ` }), String(v))));
  const p = job.progress;
  $("#detail-progress-bar").style.width = `${p.n_episodes ? (100 * p.finished) / p.n_episodes : 0}%`;
  $("#detail-progress-text").textContent = `${p.finished} of ${p.n_episodes} finished · ${p.running} running · ${p.queued} queued` + (p.failed ? ` · ${p.failed} failed` : "");
  showRate($("#detail-rate"), job);
  renderTagBreakdown($("#detail-tags"), job);
  const waiting = $("#detail-waiting");
  waiting.hidden = !job.waiting;
  waiting.textContent = job.waiting ? job.waiting[0].toUpperCase() + job.waiting.slice(1) : "";
  const error = $("#detail-error");
  error.hidden = !job.error;
  error.textContent = job.error || "";
  renderJobPlots(job, state.episodes);
}

/** A job's perturbation factors as text (`friction_scale=0.5, distractors=3`), or null. */
function perturbation(perturb) {
  const entries = Object.entries(perturb || {});
  if (!entries.length) return null;
  return entries.map(([name, value]) => `${name}=${typeof value === "object" ? JSON.stringify(value) : value}`).join(", ");
}

export async function loadEpisodes() {
  const id = state.selected;
  if (!id) return;
  const data = await api("GET", `/api/jobs/${id}/episodes`);
  if (id !== state.selected) return;
  state.episodes = data.data;
  renderEpisodes();
  followRunning();
  followVision();
}

function labelCell(episode) {
  if (episode.status !== "completed") return el("span", { class: "muted", text: episode.status });
  const history = episode.label_history || [];
  const verdict = episode.verdict;
  const cell = el("span", { class: verdict ? "yes" : "no", text: verdict ? "✓ success" : "✗ failure" });
  const details = labelDetailsText(episode);
  return details ? el("span", {}, cell, el("span", { class: "small label-details", text: ` ${details}` })) : cell;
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
      actions.append(el("button", { type: "button", class: "small", text: "watch", onclick: () => { viewerShow(e); showVision(e, { pinned: true }); } }));
    }
    if (state.viewer && e.artifacts.hdf5) {
      actions.append(el("button", { type: "button", class: "small", text: "replay", onclick: () => { viewerShow(e); showVision(e, { pinned: true }); } }));
    }
    if (jobHasVision(job) && e.status !== "queued") {
      actions.append(el("button", {
        type: "button",
        class: "small",
        text: "images",
        "aria-label": `show what the policy sees in episode ${e.index}`,
        onclick: () => showVision(e, { pinned: true }),
      }));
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
      el("td", { class: "num", text: stats.stalled_steps === undefined ? stats.steps ?? "" : `${stats.steps} (${stats.stalled_steps} stalled)` }),
      el("td", { class: "num", text: stats.seconds !== undefined ? stats.seconds.toFixed(1) : "" }),
      // A cancelled episode's note (e.g. not run: the job was decided early) is not a failure.
      el("td", { class: e.status === "cancelled" ? "error-cell note" : "error-cell", title: error || "", text: error ? error.trim().split("\n").pop() : "" }),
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
  if (jobHasVision(state.jobs.get(state.selected))) showVision(episode, { pinned: true });
  renderEpisodes();
}

export async function loadArtifacts() {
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
