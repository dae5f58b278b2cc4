// What a label says besides yes / no: failure tags (one tap each), how far the episode got
// (0-100), a note, and who labels (a name set once in this browser). Nothing here is
// required: Yes and No send the label with whatever was chosen.

import { $, el } from "./dom.js";

const NAME_KEY = "dexdash-operator";
let draft = null; // the label being composed: { prompt, tags: Set, progress, note }

export function operatorName() {
  return (localStorage.getItem(NAME_KEY) || "").trim();
}

/** The name field (`#operator-name`): filled from this browser, kept as it is typed. */
export function setupOperatorName() {
  const input = $("#operator-name");
  if (!input) return;
  input.value = operatorName();
  input.addEventListener("input", () => localStorage.setItem(NAME_KEY, input.value.trim()));
}

/** The body fields of a label (tags, progress, note), those the operator gave. */
export function labelFields(prompt) {
  if (!draft || draft.prompt !== prompt.id) return {};
  const fields = {};
  if (draft.tags.size) fields.tags = [...draft.tags];
  if (draft.progress !== null) fields.progress = draft.progress;
  if (draft.note.trim()) fields.note = draft.note.trim();
  return fields;
}

function chip(tag, pressed = false) {
  const button = el("button", { type: "button", class: "tag-chip", "aria-pressed": String(pressed), text: tag });
  button.addEventListener("click", () => {
    const on = !draft.tags.has(tag);
    if (on) draft.tags.add(tag);
    else draft.tags.delete(tag);
    button.setAttribute("aria-pressed", String(on));
  });
  return button;
}

/** The extras of a label prompt in `box` (emptied for any other prompt). Kept as they are
 * while the same prompt is shown, so a refresh never loses a choice or a half-typed note. */
export function renderLabelExtras(box, prompt) {
  if (!box) return;
  if (!prompt || prompt.kind !== "label") {
    draft = null;
    box.replaceChildren();
    box.hidden = true;
    return;
  }
  box.hidden = false;
  if (draft?.prompt === prompt.id && box.childElementCount) return;
  draft = { prompt: prompt.id, tags: new Set(), progress: null, note: "" };
  const chips = el("div", { class: "tag-chips", role: "group", "aria-label": "failure tags" }, (prompt.tags || []).map((t) => chip(t)));
  const other = el("input", { type: "text", class: "tag-other", maxlength: "64", placeholder: "other tag", "aria-label": "another tag" });
  other.addEventListener("change", () => {
    const tag = other.value.trim();
    other.value = "";
    if (!tag || draft.tags.has(tag)) return;
    draft.tags.add(tag);
    chips.append(chip(tag, true));
  });
  const shown = el("output", { class: "progress-value", text: "–" });
  const progress = el("input", { type: "range", min: "0", max: "100", step: "10", value: "0", class: "label-progress", "aria-label": "progress, 0 to 100" });
  progress.addEventListener("input", () => {
    draft.progress = Number(progress.value);
    shown.textContent = `${draft.progress}`;
  });
  const note = el("input", { type: "text", class: "label-note", maxlength: "2000", placeholder: "note", "aria-label": "note" });
  note.addEventListener("input", () => (draft.note = note.value));
  box.replaceChildren(
    chips,
    el("div", { class: "label-more" }, other, el("label", { class: "progress-label" }, "progress ", progress, shown), note),
  );
}

/** A job's failure-tag breakdown (`stats.Failure_Tags`) in `box`, hidden when none. */
export function renderTagBreakdown(box, job) {
  if (!box) return;
  const tags = job?.stats?.Failure_Tags;
  box.hidden = !tags;
  if (!tags) return box.replaceChildren();
  const rows = Object.entries(tags.counts).map(([tag, n]) => el("li", {}, el("span", { class: "tag-name", text: tag }), el("span", { class: "tag-count", text: ` ${n}` })));
  if (tags.n_untagged) rows.push(el("li", { class: "muted" }, `untagged ${tags.n_untagged}`));
  box.replaceChildren(el("div", { class: "small", text: `Why ${tags.n_failures} episode${tags.n_failures === 1 ? "" : "s"} failed` }), el("ul", { class: "tag-list" }, rows));
}

/** An episode's label details as a short text ("missed grasp, timeout · progress 40"). */
export function labelDetailsText(episode) {
  const history = episode.label_history || [];
  const last = history[history.length - 1];
  if (!last) return "";
  const parts = [];
  if (last.tags?.length) parts.push(last.tags.join(", "));
  if (last.progress !== null && last.progress !== undefined) parts.push(`progress ${last.progress}`);
  if (last.note) parts.push(`“${last.note}”`);
  return parts.join(" · ");
}
