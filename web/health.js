// What is wrong with the server (a full disk, a read-only start, a stalled supervisor), in
// a banner above everything; read from /api/health now and every few seconds.

import { api } from "./api.js";
import { $ } from "./dom.js";

const HEALTH_POLL_MS = 5000;
const SERVER_TROUBLE = {
  disk_full: (h) => `The server's disk is full: ${h.disk.reason}. No episode starts and new jobs are refused until space is freed; work resumes by itself.`,
  read_only: (h) => `${h.read_only}. Past jobs and their files can be read; new work is refused until space is freed.`,
  supervisor_stalled: (h) => `The worker supervisor has not answered for ${Math.round(h.supervisor.heartbeat_age_s ?? 0)} s: episodes may not be started or retried.`,
};

let shownStatus = null;
let onChange = () => {};

function showHealth(health) {
  if (shownStatus !== null && health.status !== shownStatus) onChange();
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

export function followHealth(health, changed) {
  // Show `health` (GET /api/health) now, then poll; `changed()` when the status changes.
  onChange = changed;
  showHealth(health);
  setTimeout(pollHealth, HEALTH_POLL_MS);
}
