// Which view the right column shows: a job, a comparison, a sweep, a robustness run or a
// leaderboard.

import { $ } from "./dom.js";
import { state } from "./state.js";

const VIEWS = { job: "#job-detail", compare: "#compare-view", sweep: "#sweep-view", robustness: "#robustness-view", leaderboard: "#leaderboard-view" };

/** Show view `name` (job, compare, sweep, robustness or leaderboard) and hide the others. */
export function showView(name) {
  state.view = name;
  for (const [key, selector] of Object.entries(VIEWS)) {
    $(selector).hidden = key !== name || (key === "job" && !state.selected);
  }
  $("#placeholder").hidden = name !== "job" || Boolean(state.selected);
  // The operator's panel belongs to the selected job; a prompt that comes shows it again.
  if (name !== "job") $("#operator-panel").hidden = true;
}
