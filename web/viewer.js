// The embedded live 3D viewer (viser): which episode it shows.

import { api } from "./api.js";
import { $ } from "./dom.js";
import { state } from "./state.js";

export async function loadViewer() {
  try {
    const viewer = await api("GET", "/api/viewer");
    state.viewer = viewer.enabled ? viewer : null;
  } catch {
    state.viewer = null;
  }
}

const LOOPBACK = new Set(["localhost", "127.0.0.1", "[::1]"]);

export function viewerUrl() {
  // The viewer listens on its own port of the host this page came from; a private
  // server's on its loopback only (reached from elsewhere through an SSH tunnel).
  if (!state.viewer) return null;
  if (state.viewer.loopback_only && !LOOPBACK.has(location.hostname)) return null;
  return `${location.protocol}//${location.hostname}:${state.viewer.port}/`;
}

export function showViewer() {
  const box = $("#viewer-box");
  const url = viewerUrl();
  box.hidden = !url || !state.selected;
  if (!url) return;
  const frame = $("#viewer-frame");
  if (frame.getAttribute("src") !== url) frame.src = url;
  $("#viewer-link").href = url;
}

export async function viewerShow(episode, { quiet = false } = {}) {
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

export async function followRunning() {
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
