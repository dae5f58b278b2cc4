// What the page knows: the jobs, the selection, the prompt shown, the token.

export const FINAL = new Set(["completed", "failed", "cancelled"]);
export const state = {
  jobs: new Map(), // id -> job (as GET /api/jobs returns it; events update status/progress)
  order: [], // job ids, newest first
  selected: null,
  episodes: [],
  prompt: null, // GET /api/jobs/{id}/prompt of the selected job
  promptNote: "",
  promptRequests: 0, // GET .../prompt requests sent: only the newest one's answer is shown
  compare: new Set(),
  view: "job", // what the right column shows: job, compare, sweep, robustness or leaderboard (views.js)
  sweeps: new Map(), // id -> sweep (as GET /api/sweeps returns it)
  sweep: null, // the sweep shown
  robustnessRuns: new Map(), // id -> robustness run (as GET /api/robustness returns it)
  robustness: null, // the robustness run shown
  tasks: null,
  jobFields: null, // the job request's fields (OpenAPI): the form's bounds
  viewer: null,
  shownVideo: null,
  visionPinned: false, // the episode whose images are shown was chosen (not the running one)
  token: localStorage.getItem("dexdash-token") || "",
};
