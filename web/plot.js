// Small SVG charts drawn in the page, no library: axes with round ticks, intervals (a point
// with whiskers) in rows or along an axis, histograms, and a band over episodes. Colours come
// from the page's CSS variables (the `.plot` rules of style.css); each chart takes the width
// of its box and is drawn again when that width changes.

const NS = "http://www.w3.org/2000/svg";
const CHAR_PX = 6.4; // about one character of the 11 px tick font: labels are fitted by it
const TICK_PX = 4;
const MIN_WIDTH_PX = 200;

/** An SVG element with attributes and children (strings become text). */
export function svg(tag, attrs = {}, ...children) {
  const node = document.createElementNS(NS, tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value !== undefined && value !== null && value !== false) node.setAttribute(key, value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

/** The linear map of the domain [d0, d1] onto the range [r0, r1]. */
export function linear([d0, d1], [r0, r1]) {
  const k = d1 === d0 ? 0 : (r1 - r0) / (d1 - d0);
  return (v) => r0 + (v - d0) * k;
}

// Decimal rounding noise (0.30000000000000004) kept out of ticks and bin edges.
const tidy = (v) => Number(v.toPrecision(12));

function niceStep(raw) {
  if (!(raw > 0)) return 1;
  const power = 10 ** Math.floor(Math.log10(raw));
  const f = raw / power;
  return (f <= 1 ? 1 : f <= 2 ? 2 : f <= 5 ? 5 : 10) * power;
}

/** About `count` round ticks (1, 2 or 5 times a power of ten) in [lo, hi], `minStep` apart at least. */
export function niceTicks(lo, hi, count = 5, minStep = 0) {
  const step = Math.max(minStep, niceStep((hi - lo) / Math.max(1, count)));
  const first = Math.ceil(lo / step - 1e-9);
  const ticks = [];
  for (let i = first; i * step <= hi + step * 1e-9; i++) ticks.push(tidy(i * step));
  return ticks;
}

/** Tick labels with as many decimals as the ticks' spacing needs. */
export function tickFormat(ticks) {
  const step = ticks.length > 1 ? ticks[1] - ticks[0] : Math.abs(ticks[0] || 1);
  const decimals = Math.max(0, Math.min(6, -Math.floor(Math.log10(step) + 1e-9)));
  return (v) => v.toFixed(decimals);
}

/** Percent labels of values in 0..1. */
export const percent = (v) => `${tidy(100 * v)}%`;

/**
 * Equal-width bins over `values`, on round edges: `[{lo, hi, count}]`, a value v in the bin
 * with lo <= v < hi. `integer` values get integer widths (1 at least).
 */
export function bins(values, { integer = false } = {}) {
  if (!values.length) return [];
  const lo = Math.min(...values);
  const hi = Math.max(...values);
  // Sturges' rule for how many, at most 20; one round width for all.
  const want = Math.min(20, Math.ceil(Math.log2(values.length)) + 1);
  // All alike: one narrow bin (a unit for integers, a tenth of the value else).
  let width = hi > lo ? niceStep((hi - lo) / want) : integer ? 1 : niceStep(Math.abs(lo) / 10 || 1);
  if (integer) width = Math.max(1, Math.ceil(width));
  const start = Math.floor(lo / width + 1e-9);
  const count = Math.floor(hi / width + 1e-9) - start + 1;
  const out = Array.from({ length: count }, (_, i) => ({ lo: tidy((start + i) * width), hi: tidy((start + i + 1) * width), count: 0 }));
  for (const v of values) out[Math.min(count - 1, Math.max(0, Math.floor(v / width + 1e-9) - start))].count += 1;
  return out;
}

// The observer that redraws a box's chart when its width changes (one per box).
const resizing = new WeakMap();

/**
 * Draw a chart in `box`: an `<svg role="img">` as wide as the box, `height` px tall (or
 * `height(width)`), named by `label` (its aria-label and `<title>`). `draw(root, width,
 * height)` adds the marks.
 */
export function chart(box, { label, height: heightOf, draw }) {
  const render = () => {
    const width = Math.max(MIN_WIDTH_PX, Math.floor(box.clientWidth || 320));
    const height = typeof heightOf === "function" ? heightOf(width) : heightOf;
    const root = svg("svg", { class: "plot", width, height, viewBox: `0 0 ${width} ${height}`, role: "img", "aria-label": label },
      svg("title", {}, label));
    draw(root, width, height);
    box.dataset.width = width;
    box.replaceChildren(root);
  };
  render();
  resizing.get(box)?.disconnect();
  const observer = new ResizeObserver(() => {
    const width = Math.floor(box.clientWidth);
    if (width && width !== Number(box.dataset.width)) render();
  });
  observer.observe(box);
  resizing.set(box, observer);
}

/** Remove the chart from `box` (and stop following its width). */
export function clearChart(box) {
  resizing.get(box)?.disconnect();
  resizing.delete(box);
  delete box.dataset.width;
  box.replaceChildren();
}

// A label cut to `px` of width, with an ellipsis.
function fit(text, px) {
  const chars = Math.max(1, Math.floor(px / CHAR_PX));
  return text.length <= chars ? text : `${text.slice(0, Math.max(1, chars - 1))}…`;
}

function axisX(root, { x, ticks, format, y, left, right, label, top, grid = true }) {
  const g = svg("g", { class: "axis axis-x" });
  if (grid) for (const t of ticks) g.append(svg("line", { class: "grid", x1: x(t), x2: x(t), y1: top, y2: y }));
  g.append(svg("line", { class: "domain", x1: left, x2: right, y1: y, y2: y }));
  for (const t of ticks) {
    g.append(svg("line", { x1: x(t), x2: x(t), y1: y, y2: y + TICK_PX }),
      svg("text", { class: "tick", x: x(t), y: y + TICK_PX + 11, "text-anchor": "middle" }, format(t)));
  }
  if (label) {
    // Centred under the plot, or under the whole chart when longer than the plot is wide.
    const width = Number(root.getAttribute("width"));
    const cx = label.length * CHAR_PX > right - left ? width / 2 : (left + right) / 2;
    g.append(svg("text", { class: "axis-label", x: cx, y: y + 32, "text-anchor": "middle" }, fit(label, width - 8)));
  }
  root.append(g);
}

function axisY(root, { y, ticks, format, x, top, bottom, label, right }) {
  const g = svg("g", { class: "axis axis-y" });
  for (const t of ticks) g.append(svg("line", { class: "grid", x1: x, x2: right, y1: y(t), y2: y(t) }));
  g.append(svg("line", { class: "domain", x1: x, x2: x, y1: top, y2: bottom }));
  for (const t of ticks) {
    g.append(svg("line", { x1: x - TICK_PX, x2: x, y1: y(t), y2: y(t) }),
      svg("text", { class: "tick", x: x - TICK_PX - 2, y: y(t) + 4, "text-anchor": "end" }, format(t)));
  }
  if (label) {
    const cy = (top + bottom) / 2;
    g.append(svg("text", { class: "axis-label", x: 11, y: cy, transform: `rotate(-90 11 ${cy})`, "text-anchor": "middle" }, fit(label, bottom - top)));
  }
  root.append(g);
}

// A point with whiskers from lo to hi, along x (`vertical` false) or y; its data in data-*.
function whisker(scale, { value, lo, hi, at, vertical, tip, name, className = "" }) {
  const g = svg("g", { class: `mark ${className}`.trim(), "data-name": name, "data-value": value, "data-lo": lo, "data-hi": hi }, svg("title", {}, tip));
  const cap = 5;
  const line = (a0, b0, a1, b1) => svg("line", vertical ? { x1: b0, y1: a0, x2: b1, y2: a1 } : { x1: a0, y1: b0, x2: a1, y2: b1 });
  if (lo !== null && hi !== null) {
    g.append(
      line(scale(lo), at, scale(hi), at),
      line(scale(lo), at - cap, scale(lo), at + cap),
      line(scale(hi), at - cap, scale(hi), at + cap),
    );
  }
  if (value !== null) {
    const [cx, cy] = vertical ? [at, scale(value)] : [scale(value), at];
    g.append(svg("circle", { cx, cy, r: 4.5 }));
  }
  return g;
}

/**
 * Intervals in rows on one horizontal axis: `rows` of `{name, value, lo, hi, tip}` (value and
 * the interval may be null: nothing to show yet); `domain` [lo, hi] (0..1 by default; null:
 * the rows' extent, rounded out to ticks); `format` the tick labels; `reference` a value drawn as a dashed line.
 */
export function intervalRows(box, { label, rows, xLabel, domain = [0, 1], format = null, reference = null }) {
  const top = 8;
  const namePx = Math.max(...rows.map((r) => r.name.length)) * CHAR_PX + 12;
  // Names longer than 40% of the width go above their rows (a phone), else beside them.
  const stacked = (width) => namePx > width * 0.4;
  const rowPx = (width) => (stacked(width) ? 40 : 26);
  chart(box, {
    label,
    height: (width) => top + rows.length * rowPx(width) + 40,
    draw(root, width) {
      const left = stacked(width) ? 12 : Math.round(namePx);
      const right = width - 16;
      const bottom = top + rows.length * rowPx(width);
      const count = Math.max(2, Math.floor((right - left) / 60));
      let [d0, d1] = domain || extent(rows, reference);
      let ticks = niceTicks(d0, d1, count);
      if (!domain && ticks.length > 1) {
        const step = ticks[1] - ticks[0];
        [d0, d1] = [tidy(Math.floor(d0 / step + 1e-9) * step), tidy(Math.ceil(d1 / step - 1e-9) * step)];
        ticks = niceTicks(d0, d1, count);
      }
      // A few pixels inside the axis' ends: a point at 0% or 100% stays clear of the edge.
      const x = linear([d0, d1], [left + 6, right - 6]);
      axisX(root, { x, ticks, format: format || tickFormat(ticks), y: bottom, left, right, top, label: xLabel });
      if (reference !== null) root.append(svg("line", { class: "ref", x1: x(reference), x2: x(reference), y1: top, y2: bottom }));
      rows.forEach((r, i) => {
        const name = svg("title", {}, r.name);
        if (stacked(width)) {
          const at = top + i * rowPx(width) + 27;
          root.append(
            svg("text", { class: "row-label", x: left, y: at - 13, "text-anchor": "start" }, name, fit(r.name, right - left)),
            whisker(x, { ...r, at, vertical: false }),
          );
        } else {
          const at = top + (i + 0.5) * rowPx(width);
          root.append(
            svg("text", { class: "row-label", x: left - 8, y: at + 4, "text-anchor": "end" }, name, fit(r.name, left - 10)),
            whisker(x, { ...r, at, vertical: false }),
          );
        }
      });
    },
  });
}

function extent(rows, reference) {
  const values = rows.flatMap((r) => [r.lo, r.hi, r.value]).filter((v) => v !== null && v !== undefined);
  if (reference !== null) values.push(reference);
  if (!values.length) return [0, 1];
  const [lo, hi] = [Math.min(...values), Math.max(...values)];
  const pad = hi > lo ? (hi - lo) * 0.05 : 1;
  return [lo - pad, hi + pad];
}

/**
 * A histogram of `values` (`bins` above): bars with their counts, `xLabel` under the axis,
 * "episodes" up the side. Each bar's `data-lo`, `data-hi` and `data-count` say what it holds.
 */
export function histogram(box, { label, values, xLabel, integer = false, unit = "" }) {
  const groups = bins(values, { integer });
  chart(box, {
    label,
    height: 180,
    draw(root, width, height) {
      const [left, right, top, bottom] = [40, width - 12, 16, height - 42];
      // Integers sit in the middle of their unit: a bin from 60 holds 60, drawn 59.5 to 60.5.
      const shift = integer ? 0.5 : 0;
      const x = linear([groups[0].lo - shift, groups.at(-1).hi - shift], [left, right]);
      const most = Math.max(...groups.map((b) => b.count));
      const yTicks = niceTicks(0, most, Math.min(4, most), 1);
      const y = linear([0, Math.max(most, yTicks.at(-1))], [bottom, top]);
      const xTicks = niceTicks(groups[0].lo - shift, groups.at(-1).hi - shift, Math.max(2, Math.floor((right - left) / 70)), integer ? 1 : 0);
      axisY(root, { y, ticks: yTicks, format: (v) => String(v), x: left, right, top, bottom, label: "episodes" });
      axisX(root, { x, ticks: xTicks, format: tickFormat(xTicks), y: bottom, left, right, top, label: xLabel, grid: false });
      const range = (b) => (integer && b.hi - b.lo === 1 ? `${b.lo}` : `${b.lo}–${integer ? b.hi - 1 : b.hi}`);
      for (const b of groups) {
        const [x0, x1] = [x(b.lo - shift), x(b.hi - shift)];
        const bar = svg("g", { class: "bar", "data-lo": b.lo, "data-hi": b.hi, "data-count": b.count },
          svg("title", {}, `${range(b)}${unit}: ${b.count} episode${b.count === 1 ? "" : "s"}`),
          svg("rect", { x: x0 + 0.5, y: y(b.count), width: Math.max(1, x1 - x0 - 1), height: bottom - y(b.count) }));
        if (b.count && x1 - x0 >= 14) bar.append(svg("text", { class: "count", x: (x0 + x1) / 2, y: y(b.count) - 3, "text-anchor": "middle" }, b.count));
        root.append(bar);
      }
    },
  });
}

/**
 * Intervals along a horizontal axis of `points` `{x, name, value, lo, hi, tip}`: at their
 * numeric `x`, or one after another named by `name` when `named`; joined by a line. The
 * point whose `best` is true is ringed and labelled "best"; `reference` {value, label} a
 * dashed level line (a control's rate). The vertical axis is 0..1.
 */
export function intervalSeries(box, { label, points, xLabel, yLabel, named = false, reference = null }) {
  chart(box, {
    label,
    height: 240,
    draw(root, width, height) {
      const [left, right, top, bottom] = [54, width - 16, 28, height - 42];
      // 0% a little above the axis: a point there (and the ring of the best) stays clear of it.
      const y = linear([0, 1], [bottom - 8, top]);
      const yTicks = niceTicks(0, 1, 5);
      axisY(root, { y, ticks: yTicks, format: percent, x: left, right, top, bottom, label: yLabel });
      let x;
      if (named) {
        const band = (right - left) / points.length;
        x = (i) => left + (i + 0.5) * band;
        const g = svg("g", { class: "axis axis-x" }, svg("line", { class: "domain", x1: left, x2: right, y1: bottom, y2: bottom }));
        points.forEach((p, i) => g.append(
          svg("line", { x1: x(i), x2: x(i), y1: bottom, y2: bottom + TICK_PX }),
          svg("text", { class: "tick", x: x(i), y: bottom + TICK_PX + 11, "text-anchor": "middle" }, svg("title", {}, p.name), fit(p.name, band - 4)),
        ));
        g.append(svg("text", { class: "axis-label", x: (left + right) / 2, y: bottom + 32, "text-anchor": "middle" }, xLabel));
        root.append(g);
      } else {
        const xs = points.map((p) => p.x);
        const [lo, hi] = [Math.min(...xs), Math.max(...xs)];
        const pad = hi > lo ? (hi - lo) * 0.06 : 1;
        const ticks = niceTicks(lo - pad, hi + pad, Math.max(2, Math.floor((right - left) / 70)), 1);
        x = linear([lo - pad, hi + pad], [left, right]);
        axisX(root, { x, ticks, format: tickFormat(ticks), y: bottom, left, right, top, label: xLabel, grid: false });
      }
      const at = (p, i) => (named ? x(i) : x(p.x));
      if (reference) referenceLine(root, { y: y(reference.value), label: reference.label, left, right, top });
      const shown = points.map((p, i) => [p, i]).filter(([p]) => p.value !== null);
      if (shown.length > 1) {
        root.append(svg("path", { class: "trend", d: shown.map(([p, i], k) => `${k ? "L" : "M"}${at(p, i)},${y(p.value)}`).join("") }));
      }
      points.forEach((p, i) => {
        root.append(whisker(y, { ...p, at: at(p, i), vertical: true, className: p.best ? "best" : "" }));
        if (p.best && p.value !== null) {
          root.append(
            svg("circle", { class: "best-ring", cx: at(p, i), cy: y(p.value), r: 9 }),
            svg("text", { class: "best-label", x: at(p, i), y: Math.min(y(p.hi ?? p.value), y(p.value) - 9) - 6, "text-anchor": "middle" }, "best"),
          );
        }
      });
    },
  });
}

/** A dashed level line across the plot at `y`, labelled at its right end. */
function referenceLine(root, { y, label, left, right, top }) {
  root.append(
    svg("line", { class: "ref", x1: left, x2: right, y1: y, y2: y }),
    svg("text", { class: "ref-label", x: right - 4, y: y > top + 14 ? y - 5 : y + 13, "text-anchor": "end" }, label),
  );
}

/**
 * A band that changes with a count (of episodes): `history` of [n, lo, hi], on 0..1 up the
 * side and 0..`nMax` along (`xLabel`); `reference` {value, label} a dashed level line;
 * `decision` {n, label, notRunFrom} a line where it was decided; from `notRunFrom` on (the
 * episodes that ran after it were already running), the rest shaded as not run.
 */
export function bandOverEpisodes(box, { label, history, nMax, xLabel, yLabel, reference, decision = null }) {
  chart(box, {
    label,
    height: 210,
    draw(root, width, height) {
      const [left, right, top, bottom] = [54, width - 16, 14, height - 42];
      const x = linear([0, nMax], [left, right]);
      const y = linear([0, 1], [bottom, top]);
      axisY(root, { y, ticks: niceTicks(0, 1, 5), format: (v) => v.toFixed(1), x: left, right, top, bottom, label: yLabel });
      const xTicks = niceTicks(0, nMax, Math.max(2, Math.floor((right - left) / 60)), 1);
      axisX(root, { x, ticks: xTicks, format: tickFormat(xTicks), y: bottom, left, right, top, label: xLabel, grid: false });
      const from = decision?.notRunFrom;
      if (from !== undefined && from !== null && from < nMax) {
        root.append(svg("rect", { class: "not-run", x: x(from), y: top, width: x(nMax) - x(from), height: bottom - top },
          svg("title", {}, `${nMax - from} episodes not run`)));
      }
      if (history.length) {
        const upper = history.map(([n, , hi]) => `${x(n)},${y(hi)}`);
        const lower = history.map(([n, lo]) => `${x(n)},${y(lo)}`);
        root.append(
          svg("path", { class: "band", "data-points": history.length, d: `M${upper.join("L")}L${[...lower].reverse().join("L")}Z` }),
          svg("path", { class: "band-edge", d: `M${upper.join("L")}` }),
          svg("path", { class: "band-edge", d: `M${lower.join("L")}` }),
        );
      }
      referenceLine(root, { y: y(reference.value), label: reference.label, left, right, top });
      if (decision) {
        const dx = x(decision.n);
        root.append(
          svg("line", { class: "decision", x1: dx, x2: dx, y1: top, y2: bottom }),
          svg("text", { class: "decision-label", x: dx > (left + right) / 2 ? dx - 5 : dx + 5, y: top + 12, "text-anchor": dx > (left + right) / 2 ? "end" : "start" }, decision.label),
        );
      }
    },
  });
}
