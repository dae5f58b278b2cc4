// Small DOM and formatting helpers (no innerHTML anywhere: text is set as text).

export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => [...root.querySelectorAll(sel)];

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") node.className = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else if (key === "text") node.textContent = value;
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

export const pct = (x) => (x === null || x === undefined ? "–" : `${(100 * x).toFixed(0)}%`);
export const interval = (ci) => (ci ? `${pct(ci[0])}–${pct(ci[1])}` : "");

export function agentName(job) {
  const name = job.spec.agent_name || job.spec.agent || "";
  return name.startsWith("upload:") ? name.slice(7).replace(/^[0-9a-f]{12}_/, "") : name;
}

/** An agent's short name: an upload's file name, a path's last part (a "replay:" prefix kept). */
export function shortAgent(agent) {
  const name = agent.startsWith("upload:") ? agent.slice(7).replace(/^[0-9a-f]{12}_/, "") : agent;
  const scheme = name.match(/^[a-z]+:(?!\/\/)/)?.[0] || "";
  return name.includes("/") && !name.includes("://") ? scheme + name.split("/").pop() : name;
}

export function debounce(fn, ms) {
  let timer = null;
  return (...args) => {
    clearTimeout(timer);
    timer = setTimeout(() => fn(...args), ms);
  };
}

export function rateBar(rate, ci) {
  // The success rate as a dot on a 0-100% scale, with its 95% interval as a band.
  const bar = el("span", { class: "ci-bar", title: `${pct(rate)} (95% interval ${interval(ci)})` });
  if (ci) {
    bar.append(el("span", { class: "ci-band", style: `left:${ci[0] * 100}%;width:${(ci[1] - ci[0]) * 100}%` }));
  }
  if (rate !== null && rate !== undefined) {
    bar.append(el("span", { class: "ci-dot", style: `left:${rate * 100}%` }));
  }
  return bar;
}

export function showRate(box, job) {
  // A job's success rate, its counts and its 95% interval, as a number and a bar.
  box.replaceChildren();
  const p = job.progress;
  if (job.success_rate !== null && job.success_rate !== undefined) {
    box.append(
      el("span", { class: "rate-value", text: pct(job.success_rate) }),
      el("span", { class: "rate-text", text: ` success (${p.successes}/${p.completed}) · 95% interval ${interval(job.success_rate_ci95)}` }),
      rateBar(job.success_rate, job.success_rate_ci95),
    );
  } else {
    box.append(el("span", { class: "muted", text: "no episode completed yet" }));
  }
}
