// What the policy sees: the camera images of the episode shown (live while it runs, refreshed
// about twice a second; recorded ones with a step slider), and where its point cloud is.
// Hidden for a job whose policy reads no images and no cloud.

import { api } from "./api.js";
import { $, debounce, el } from "./dom.js";
import { state } from "./state.js";

const LIVE_REFRESH_MS = 500;

// The episode the box shows and how: { job, index, live, keys, steps, urls }.
let shown = null;
let timer = null;
let generation = 0; // bumps on every change of episode: late answers of an older one are dropped
const objectUrls = new Map(); // key -> object URL of the image shown (revoked when replaced)

export function jobHasVision(job) {
  // The policy of a job reads images or a cloud when its env renders them (the run plan
  // turns them on for a checkpoint that reads them, or the job asked for them).
  const kwargs = job?.spec?.env_args?.env_kwargs || {};
  return (kwargs.camera_names || []).length > 0 || Boolean(kwargs.pointcloud);
}

function hide() {
  clearTimeout(timer);
  generation += 1;
  shown = null;
  $("#vision-box").hidden = true;
  for (const url of objectUrls.values()) URL.revokeObjectURL(url);
  objectUrls.clear();
}

export function followVision() {
  // After the selected job's episodes changed: follow its running episode, else keep the
  // one shown (its images become the recorded ones once it has finished).
  const job = state.jobs.get(state.selected);
  if (!job || !jobHasVision(job)) {
    hide();
    return;
  }
  const running = state.episodes.find((e) => e.status === "running");
  const current = shown && shown.job === state.selected ? state.episodes.find((e) => e.index === shown.index) : null;
  if (running && (!current || current.status !== "running") && !state.visionPinned) {
    showVision(running);
  } else if (current && shown.live && current.status !== "running") {
    showVision(current, { pinned: state.visionPinned }); // it finished: recorded images now
  } else if (!current) {
    const last = [...state.episodes].reverse().find((e) => e.status === "completed" || e.status === "failed");
    if (last) showVision(last);
    else hide();
  }
}

export async function showVision(episode, { pinned = false } = {}) {
  // Show `episode`'s images (`pinned`: the user chose it; a new running one does not replace it).
  const job = state.jobs.get(state.selected);
  if (!job || !jobHasVision(job)) return hide();
  state.visionPinned = pinned;
  clearTimeout(timer);
  const mine = ++generation;
  const live = episode.status === "running";
  let data;
  try {
    data = await api("GET", `/api/jobs/${state.selected}/episodes/${episode.index}/observations`);
  } catch {
    data = null;
  }
  if (mine !== generation) return;
  shown = { job: state.selected, index: episode.index, live, steps: 0, keys: [] };
  $("#vision-box").hidden = false;
  $("#vision-index").textContent = episode.index;
  const images = $("#vision-images");
  images.replaceChildren();
  for (const url of objectUrls.values()) URL.revokeObjectURL(url);
  objectUrls.clear();
  const recorded = (data?.recorded || []).filter((k) => k.kind === "image");
  const liveKeys = (data?.live || []).filter((k) => k.kind === "image");
  const useRecorded = !live && recorded.length > 0;
  const keys = useRecorded ? recorded : liveKeys;
  shown.keys = keys;
  shown.recorded = useRecorded;
  shown.steps = useRecorded ? data.recorded_steps : 0;
  for (const k of keys) images.append(figure(k));
  const cloud = (useRecorded ? data.recorded : data?.live || []).find((k) => k.kind === "pointcloud")
    || (data?.live || []).find((k) => k.kind === "pointcloud");
  setNote(episode, { data, live, useRecorded, cloud });
  const row = $("#vision-step-row");
  row.hidden = !useRecorded;
  if (useRecorded) {
    const slider = $("#vision-step");
    slider.max = String(Math.max(0, shown.steps - 1));
    slider.value = "0";
    showStep(0);
  } else if (keys.length) {
    refreshLive(mine);
  } else if (live) {
    timer = setTimeout(() => showVision(episode, { pinned }), 1000); // its first frame soon
  }
}

function figure(k) {
  const camera = k.camera || k.key;
  const [height, width] = k.shape;
  return el("figure", { class: "vision-figure", "data-key": k.key },
    el("img", { alt: `${camera} camera: the image the policy sees`, width, height, "data-key": k.key }),
    el("figcaption", {}, el("b", { text: camera }), " ", el("span", { class: "muted small vision-step-of", text: "" })));
}

function setNote(episode, { data, live, useRecorded, cloud }) {
  const parts = [];
  const stateText = $("#vision-state");
  if (live) stateText.textContent = "live";
  else if (useRecorded) stateText.textContent = "recorded";
  else if (shown.keys.length) stateText.textContent = "last live frame";
  else stateText.textContent = "";
  if (!shown.keys.length && !cloud) {
    parts.push(live ? "Waiting for the first images of this episode…" : "This episode's images were not recorded (run the job with observations in the HDF5 to keep them).");
  } else if (!live && !useRecorded && shown.keys.length) {
    parts.push("Not recorded: the last image received while it ran (run the job with observations in the HDF5 to scrub through every step).");
  }
  if (cloud) {
    parts.push(`Its point cloud (${cloud.shape[0]} points) is drawn in the 3D scene${state.viewer ? " above" : " of the viewer"}${useRecorded ? " when the episode is replayed" : ""}.`);
  }
  const note = $("#vision-note");
  note.textContent = parts.join(" ");
  note.hidden = parts.length === 0;
}

async function setImage(key, url, caption) {
  // Fetch first and swap once loaded: the image never flashes empty or broken.
  const mine = generation;
  let response;
  try {
    response = await fetch(url, { cache: "no-store" });
  } catch {
    return false;
  }
  if (!response.ok || mine !== generation) return false;
  const blob = await response.blob();
  if (mine !== generation) return false;
  const img = $(`#vision-images img[data-key="${key}"]`);
  if (!img) return false;
  const objectUrl = URL.createObjectURL(blob);
  const old = objectUrls.get(key);
  objectUrls.set(key, objectUrl);
  img.src = objectUrl;
  if (old) URL.revokeObjectURL(old);
  const step = response.headers.get("X-Dexdash-Step") ?? caption;
  const camera = img.closest("figure").querySelector("b").textContent;
  img.alt = `${camera} camera: the image the policy saw at step ${step}, episode ${shown.index}`;
  img.closest("figure").querySelector(".vision-step-of").textContent = `step ${step}`;
  return true;
}

async function refreshLive(mine) {
  if (mine !== generation || !shown) return;
  if (!document.hidden) {
    await Promise.all(shown.keys.map((k) => setImage(k.key, `${k.url}?t=${Date.now()}`)));
  }
  if (mine !== generation) return;
  if (shown.live) timer = setTimeout(() => refreshLive(mine), LIVE_REFRESH_MS);
}

function showStep(step) {
  if (!shown?.recorded) return;
  $("#vision-step-value").textContent = `${step} of ${shown.steps}`;
  $("#vision-step").setAttribute("aria-valuetext", `step ${step} of ${shown.steps}`);
  for (const k of shown.keys) setImage(k.key, k.url.replace("{step}", String(step)), String(step));
}

export function setupVision() {
  const slider = $("#vision-step");
  const load = debounce((value) => showStep(value), 60);
  slider.addEventListener("input", () => {
    $("#vision-step-value").textContent = `${slider.value} of ${shown?.steps ?? 0}`;
    load(Number(slider.value));
  });
}

export function resetVision() {
  state.visionPinned = false;
  hide();
}
