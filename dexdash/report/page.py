"""`report_page`: a run (`RunRecord`), a sweep (`SweepRecord`) or a robustness run
(`RobustnessRecord`) as one self-contained HTML page: inline CSS and SVG, poster frames as
`data:` URIs linking to the videos, no script and no request. The same page is `dexdash
report`'s file and `GET /api/jobs/{id}/report`."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

from dexdash.report.posters import poster_uri
from dexdash.report.svg import histogram, interval_rows, interval_series
from dexdash.trackers.record import EpisodeRow, RunRecord, SweepRecord
from dexdash.trackers.robustness import RobustnessRecord, level_text, shown_rows

__all__ = ["report_page"]

# Where a video's link points (a relative file, the server's artifact URL), by episode.
VideoHref = Callable[[EpisodeRow], str | None]
# The video's file on this machine, for its poster frame.
VideoFile = Callable[[EpisodeRow], Path | None]
# A robustness run's level: its factor, the level, its run.
Level = tuple[str, Any, RunRecord]

_CSS = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2rem auto; max-width: 64rem;
  padding: 0 1rem; color: #1d2433; background: #fff; }
h1 { font-size: 1.5rem; margin-bottom: .25rem; } h2 { font-size: 1.15rem; margin-top: 2rem; }
h3 { font-size: 1rem; margin: 1.25rem 0 .5rem; }
.lede { font-size: 1.1rem; } .muted { color: #5b6478; }
table { border-collapse: collapse; width: 100%; font-variant-numeric: tabular-nums; }
th, td { text-align: left; padding: .3rem .5rem; border-bottom: 1px solid #dde1ea; }
th { background: #f3f5f9; } td.num { text-align: right; }
tbody + tbody tr:first-child td { border-top: 2px solid #8a93a6; }
.ok { color: #116b35; font-weight: 600; } .fail { color: #a8261b; font-weight: 600; }
.plots { display: grid; grid-template-columns: repeat(auto-fit, minmax(26rem, 1fr)); gap: 1rem; }
figure { margin: 0; } figure.single { max-width: 36rem; }
figcaption { font-size: .9rem; color: #5b6478; }
svg .grid { stroke: #e4e7ee; } svg .axis-line { stroke: #8a93a6; }
svg .tick { font-size: 11px; fill: #5b6478; } svg .axis { font-size: 12px; fill: #1d2433; }
svg .bar { fill: #4a6fd8; } svg .dot { fill: #1f3f9c; } svg .whisker { stroke: #1f3f9c;
  stroke-width: 2; } svg .reference { stroke: #a8261b; stroke-dasharray: 5 4; }
svg .series { fill: none; stroke: #4a6fd8; stroke-width: 2; }
img.poster { display: block; border-radius: 3px; }
pre { background: #f3f5f9; padding: .75rem; overflow-x: auto; font-size: .85rem; }
"""


def report_page(
    record: RunRecord | SweepRecord | RobustnessRecord,
    *,
    title: str,
    video_href: VideoHref | None = None,
    video_file: VideoFile | None = None,
) -> str:
    """The page of `record`; `video_href` gives each episode's video link and `video_file`
    its file here (default for both: the row's `video`, a path). A robustness run's page
    is its control's, with the levels' table and plot, and each level's episodes after the
    control's (the videos linked are the control's)."""
    href = video_href or (lambda e: e.video)
    file = video_file or (lambda e: None if e.video is None else Path(e.video))
    if isinstance(record, SweepRecord):
        body = _sweep(record)
    elif isinstance(record, RobustnessRecord):
        body = _run(record.run, href, file, record.levels)
    else:
        body = _run(record, href, file)
    return (
        '<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        # Nothing on the page may load from elsewhere (images are data: URIs).
        '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; '
        "img-src data:; style-src 'unsafe-inline'\">"
        f"<title>{escape(title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{escape(title)}</h1>{body}</body></html>\n"
    )


def _rate(record: RunRecord) -> str:
    rate = record.rate
    lo, hi = rate.ci95
    return (
        f"<strong>{rate.success_rate:.0%}</strong> success ({rate.successes} of {rate.n} "
        f"episodes), Wilson 95% interval {lo:.0%} to {hi:.0%}"
    )


def _run(record: RunRecord, href: VideoHref, file: VideoFile, levels: Sequence[Level] = ()) -> str:
    parts = [f'<p class="lede">{_rate(record)}</p>']
    if record.early_stop is not None:
        decided = record.early_stop.get("decided")
        at = record.early_stop.get("decided_at")
        said = "not decided" if decided is None else f"decided {decided} after {at} episodes"
        parts.append(f"<p>Early stopping: {escape(said)}.</p>")
    parts.append("<h2>Settings</h2>" + _settings(record))
    parts.append('<h2>Plots</h2><div class="plots">' + _plots(record) + "</div>")
    if record.robustness:
        parts.append("<h2>Robustness</h2>" + _robustness(record))
    parts.append("<h2>Episodes</h2>")
    if levels:
        parts.append(f"<h3>The control</h3>{_episodes(record, href, file)}")
        parts.append("<h3>Each level</h3>" + _level_episodes(levels))
    else:
        parts.append(_episodes(record, href, file))
    return "".join(parts)


def _level_episodes(levels: Sequence[Level]) -> str:
    """Every level's episodes, a group of rows per level in the table's order, each row
    led by its factor and level."""
    groups = [
        [{"factor": factor, "level": level_text(level), **_episode_cells(e)} for e in run.episodes]
        for factor, level, run in levels
    ]
    return _table(*groups)


def _episode_cells(e: EpisodeRow) -> dict[str, object]:
    """An episode as a row of a table of several runs' episodes (after the run's columns)."""
    return {
        "#": e.index,
        "seed": e.seed,
        "success": "—" if e.success is None else "yes" if e.success else "no",
        "steps": e.steps,
        "seconds": f"{e.seconds:.2f}",
        "error": _last_line(e.error),
    }


def _robustness(record: RunRecord) -> str:
    """The levels against the control: a plot of every rate with its interval (the
    control's rate dashed), and the table of the rows."""
    rate = record.rate
    lo, hi = rate.ci95
    rates = [(f"control {rate.successes}/{rate.n}", rate.success_rate, lo, hi)]
    for row in record.robustness:
        if row.get("success_rate") is not None:
            row_lo, row_hi = row["interval"]
            name = f"{row['factor']}={level_text(row['level'])}"
            rates.append((name, row["success_rate"], row_lo, row_hi))
    plot = interval_rows(
        "success rate of the control and each level", rates, reference=rate.success_rate
    )
    caption = (
        "Each level ran on the control's seeds; p: exact McNemar test of the level against "
        "the control on their paired episodes, Holm-adjusted across the levels"
    )
    return f'<figure class="single">{plot}<figcaption>{caption}</figcaption></figure>' + _table(
        shown_rows(record.robustness)
    )


def _settings(record: RunRecord) -> str:
    rows = "".join(
        f"<tr><th>{escape(k)}</th><td>{escape(str(v))}</td></tr>"
        for k, v in record.settings.items()
        if k != "plan" and v is not None
    )
    plan = record.settings.get("plan")
    more = ""
    if plan:
        text = json.dumps(plan, indent=2, sort_keys=True, default=str)
        more = f"<details><summary>The run plan</summary><pre>{escape(text)}</pre></details>"
    return f"<table>{rows}</table>{more}"


def _plots(record: RunRecord) -> str:
    rate = record.rate
    lo, hi = rate.ci95
    target = (record.early_stop or {}).get("target")
    figures = [
        (
            "Success rate",
            interval_rows(
                f"success rate {rate.success_rate:.0%}, 95% interval {lo:.0%} to {hi:.0%}",
                [(f"{rate.successes}/{rate.n}", rate.success_rate, lo, hi)],
                reference=target if isinstance(target, int | float) else None,
            ),
        ),
        (
            "Episode lengths (steps)",
            histogram(
                "steps per episode",
                [e.steps for e in record.episodes],
                x_label="steps per episode",
                integer=True,
            ),
        ),
        (
            "Episode lengths (seconds)",
            histogram(
                "seconds per episode",
                [e.seconds for e in record.episodes],
                x_label="seconds per episode",
            ),
        ),
    ]
    latencies = [e.latency_ms for e in record.episodes if e.steps and e.latency_ms > 0]
    if latencies:
        figures.append(
            (
                "Policy latency",
                histogram(
                    "mean policy latency per episode (ms)",
                    latencies,
                    x_label="mean policy latency per episode (ms)",
                ),
            )
        )
    return "".join(
        f"<figure>{svg}<figcaption>{name}</figcaption></figure>" for name, svg in figures
    )


def _episodes(record: RunRecord, href: VideoHref, file: VideoFile) -> str:
    head = "<tr><th>#</th><th>seed</th><th>success</th><th>steps</th><th>seconds</th>"
    head += "<th>latency (ms)</th><th>video</th><th>error</th></tr>"
    rows = []
    for e in record.episodes:
        verdict = "—" if e.success is None else "yes" if e.success else "no"
        cls = "" if e.success is None else "ok" if e.success else "fail"
        rows.append(
            f"<tr><td class='num'>{e.index}</td><td class='num'>{e.seed}</td>"
            f"<td class='{cls}'>{verdict}</td><td class='num'>{e.steps}</td>"
            f"<td class='num'>{e.seconds:.2f}</td>"
            f"<td class='num'>{'' if not e.latency_ms else f'{e.latency_ms:.1f}'}</td>"
            f"<td>{_video(e, href, file)}</td><td>{escape(_last_line(e.error))}</td></tr>"
        )
    return f"<table>{head}{''.join(rows)}</table>"


def _last_line(error: str | None) -> str:
    """A traceback's last line (the exception), the row's error."""
    lines = (error or "").strip().splitlines()
    return lines[-1] if lines else ""


def _video(episode: EpisodeRow, href: VideoHref, file: VideoFile) -> str:
    if episode.video is None:
        return ""
    link, path = href(episode), file(episode)
    poster = poster_uri(path) if path is not None and path.is_file() else None
    inner = (
        f'<img class="poster" src="{poster}" alt="the last frame of episode {episode.index}">'
        if poster
        else "video"
    )
    return inner if link is None else f'<a href="{escape(link)}">{inner}</a>'


def _sweep(sweep: SweepRecord) -> str:
    rows = sweep.point_rows()
    points = [(r["step"], r["success_rate"], r["ci95_low"], r["ci95_high"]) for r in rows]
    keyed = "epoch" if all(r["epoch"] is not None for r in rows) else "position in the sweep"
    parts = []
    if sweep.best is not None:
        parts.append(f'<p class="lede">Best: <strong>{escape(sweep.best)}</strong></p>')
    if sweep.comparison:
        c = sweep.comparison
        said = "distinguishable" if c.get("distinguishable") else "not distinguishable"
        parts.append(
            f"<p>Best against the runner-up: exact McNemar p = {c.get('p_value', 0):.3g} over "
            f"{c.get('n_pairs')} paired episodes: {said} at {c.get('alpha')}.</p>"
        )
    parts.append(
        "<h2>Success rate by checkpoint</h2><figure>"
        + interval_series("success rate by checkpoint", points, x_label=keyed)
        + "</figure>"
    )
    shown = [
        {
            "agent": r["agent"],
            "epoch": "" if r["epoch"] is None else r["epoch"],
            "successes": f"{r['successes']}/{r['episodes']}",
            "success rate": f"{r['success_rate']:.0%}",
            "95% interval": f"{r['ci95_low']:.0%} to {r['ci95_high']:.0%}",
            "best": "yes" if r["best"] else "",
        }
        for r in rows
    ]
    parts.append("<h2>Checkpoints</h2>" + _table(shown))
    episodes = [
        {
            "agent": point.settings.get("agent"),
            "epoch": "" if point.epoch is None else point.epoch,
            **_episode_cells(e),
        }
        for point in sweep.points
        for e in point.episodes
    ]
    parts.append("<h2>Episodes</h2>" + _table(episodes))
    return "".join(parts)


def _table(*groups: Sequence[Mapping[str, object]]) -> str:
    """The rows as a table, the columns the first row's; each group a body of its own (a
    line between groups), empty groups left out."""
    shown = [rows for rows in groups if rows]
    if not shown:
        return "<p class='muted'>none</p>"
    columns = list(shown[0][0])
    head = "".join(f"<th>{escape(str(c))}</th>" for c in columns)
    bodies = "".join(
        "<tbody>"
        + "".join(
            "<tr>" + "".join(f"<td>{escape(str(r.get(c, '')))}</td>" for c in columns) + "</tr>"
            for r in rows
        )
        + "</tbody>"
        for rows in shown
    )
    return f"<table><thead><tr>{head}</tr></thead>{bodies}</table>"
