"""The report's plots as inline SVG text, the dashboard's kinds (`web/plot.js`): a success
rate with its interval (`interval_rows`), a histogram with round bins (`histogram`), and a
rate with its interval over a sweep's epochs (`interval_series`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

__all__ = ["Bin", "bins", "histogram", "interval_rows", "interval_series"]

WIDTH, LEFT, RIGHT, TOP, BOTTOM = 560, 56, 16, 12, 40
NAME_PX_PER_CHAR = 6.5  # a tick label's width per character, at 11px


@dataclass(frozen=True)
class Bin:
    lo: float
    hi: float
    count: int


def _nice_step(raw: float) -> float:
    power = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    for factor in (1, 2, 5, 10):
        if raw <= factor * power:
            return factor * power
    return 10 * power


def bins(values: Sequence[float], *, integer: bool = False) -> list[Bin]:
    """Equal-width bins on round edges (Sturges' rule, at most 20), as the dashboard's."""
    if not values:
        return []
    lo, hi = min(values), max(values)
    want = min(20, math.ceil(math.log2(len(values))) + 1)
    if hi > lo:
        width = _nice_step((hi - lo) / want)
    else:
        width = 1.0 if integer else _nice_step(abs(lo) / 10 or 1.0)
    if integer:
        width = max(1.0, math.ceil(width))
    start = math.floor(lo / width + 1e-9)
    n = math.floor(hi / width + 1e-9) - start + 1
    counts = [0] * n
    for v in values:
        counts[min(n - 1, max(0, math.floor(v / width + 1e-9) - start))] += 1
    return [Bin((start + i) * width, (start + i + 1) * width, c) for i, c in enumerate(counts)]


def _figure(label: str, height: int, marks: list[str]) -> str:
    body = "".join(marks)
    return (
        f'<svg role="img" aria-label="{escape(label)}" viewBox="0 0 {WIDTH} {height}" '
        f'width="100%" xmlns="http://www.w3.org/2000/svg"><title>{escape(label)}</title>'
        f"{body}</svg>"
    )


def _text(x: float, y: float, text: str, anchor: str = "middle", cls: str = "tick") -> str:
    return (
        f'<text x="{x:.1f}" y="{y:.1f}" text-anchor="{anchor}" class="{cls}">{escape(text)}</text>'
    )


def _line(x1: float, y1: float, x2: float, y2: float, cls: str) -> str:
    return f'<line x1="{x1:.1f}" y1="{y1:.1f}" x2="{x2:.1f}" y2="{y2:.1f}" class="{cls}"/>'


def _percent(v: float) -> str:
    return f"{v:.0%}"


def interval_rows(
    label: str, rows: Sequence[tuple[str, float, float, float]], *, reference: float | None = None
) -> str:
    """Rates with their intervals, a row each (`(name, value, lo, hi)`), on [0, 1]; a dashed
    line at `reference` (an early-stopping target, the control's rate). The names' margin
    is as wide as the longest needs."""
    height = TOP + BOTTOM + 28 * len(rows)
    left = max([LEFT, *(NAME_PX_PER_CHAR * len(name) + 12 for name, *_ in rows)])
    span = WIDTH - left - RIGHT

    def x(v: float) -> float:
        return left + span * v

    marks = []
    for tick in (0.0, 0.25, 0.5, 0.75, 1.0):
        marks += [_line(x(tick), TOP, x(tick), height - BOTTOM, "grid")]
        marks += [_text(x(tick), height - BOTTOM + 16, _percent(tick))]
    marks.append(
        _text(left + span / 2, height - 6, "success rate (Wilson 95% interval)", cls="axis")
    )
    if reference is not None:
        marks.append(_line(x(reference), TOP, x(reference), height - BOTTOM, "reference"))
    for i, (name, value, lo, hi) in enumerate(rows):
        y = TOP + 14 + 28 * i
        marks += [
            _line(x(lo), y, x(hi), y, "whisker"),
            _line(x(lo), y - 6, x(lo), y + 6, "whisker"),
            _line(x(hi), y - 6, x(hi), y + 6, "whisker"),
            f'<circle cx="{x(value):.1f}" cy="{y:.1f}" r="5" class="dot"/>',
            _text(left - 6, y + 4, name, anchor="end"),
        ]
    return _figure(label, height, marks)


def histogram(label: str, values: Sequence[float], *, x_label: str, integer: bool = False) -> str:
    """Counts of `values` in round bins, as bars."""
    found = bins(values, integer=integer)
    height = 200
    if not found:
        return _figure(label, height, [_text(WIDTH / 2, height / 2, "no values")])
    top = max(b.count for b in found)
    span_x, span_y = WIDTH - LEFT - RIGHT, height - TOP - BOTTOM
    lo, hi = found[0].lo, found[-1].hi

    def x(v: float) -> float:
        return LEFT + span_x * (v - lo) / (hi - lo)

    def y(c: float) -> float:
        return height - BOTTOM - span_y * c / top

    marks = []
    for b in found:
        left, width = x(b.lo) + 1, max(1.0, x(b.hi) - x(b.lo) - 2)
        marks.append(
            f'<rect x="{left:.1f}" y="{y(b.count):.1f}" width="{width:.1f}" '
            f'height="{height - BOTTOM - y(b.count):.1f}" class="bar"><title>{b.lo:g} to {b.hi:g}: '
            f"{b.count}</title></rect>"
        )
    for edge in (lo, (lo + hi) / 2, hi):
        marks.append(_text(x(edge), height - BOTTOM + 16, f"{edge:.4g}"))
    for count in sorted({0, top}):
        marks.append(_text(LEFT - 6, y(count) + 4, str(count), anchor="end"))
    marks.append(_line(LEFT, height - BOTTOM, WIDTH - RIGHT, height - BOTTOM, "axis-line"))
    marks.append(_text(LEFT + span_x / 2, height - 6, x_label, cls="axis"))
    return _figure(label, height, marks)


def interval_series(
    label: str, points: Sequence[tuple[float, float, float, float]], *, x_label: str
) -> str:
    """Rates with their intervals over steps (`(step, value, lo, hi)`): a sweep's curve."""
    height = 240
    span_x, span_y = WIDTH - LEFT - RIGHT, height - TOP - BOTTOM
    steps = [p[0] for p in points] or [0.0]
    lo, hi = min(steps), max(steps)
    pad = (hi - lo) * 0.05 or 1.0

    def x(v: float) -> float:
        return LEFT + span_x * (v - lo + pad) / (hi - lo + 2 * pad)

    def y(v: float) -> float:
        return height - BOTTOM - span_y * v

    marks = []
    for tick in (0.0, 0.5, 1.0):
        marks += [_line(LEFT, y(tick), WIDTH - RIGHT, y(tick), "grid")]
        marks += [_text(LEFT - 6, y(tick) + 4, _percent(tick), anchor="end")]
    path = " ".join(
        f"{'M' if i == 0 else 'L'}{x(s):.1f},{y(v):.1f}" for i, (s, v, _, _) in enumerate(points)
    )
    if path:
        marks.append(f'<path d="{path}" class="series"/>')
    for step, value, low, high in points:
        marks += [
            _line(x(step), y(low), x(step), y(high), "whisker"),
            f'<circle cx="{x(step):.1f}" cy="{y(value):.1f}" r="4" class="dot"><title>{step:g}: '
            f"{value:.0%} ({low:.0%} to {high:.0%})</title></circle>",
            _text(x(step), height - BOTTOM + 16, f"{step:g}"),
        ]
    marks.append(_text(LEFT + span_x / 2, height - 6, x_label, cls="axis"))
    return _figure(label, height, marks)
