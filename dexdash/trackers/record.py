"""What a tracker, a report and a CSV table are given: a run as `RunRecord` (its settings,
a row per episode, its early-stopping decision, a few videos) and a sweep as `SweepRecord`
(one run per checkpoint). Built from `dexdash.evaluate`'s `EvalResult` here, and from a
server job's rows by `dexdash.api` (`record_of_job`), so that every destination reads one
typed record whichever way the run was made."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.stats.rates import Rate

if TYPE_CHECKING:
    from dexdash.rollout.eval_result import EvalResult
    from dexdash.rollout.sweep import SweepResult

__all__ = [
    "EPISODE_COLUMNS",
    "MAX_VIDEOS",
    "EpisodeRow",
    "RunRecord",
    "SweepRecord",
    "csv_table",
    "markdown_rows",
    "record_of_result",
    "record_of_sweep",
    "run_name",
]

# How many episode videos a tracker is sent: enough to see the policy, few enough to be cheap.
MAX_VIDEOS = 3
EPISODE_COLUMNS = (
    "index", "seed", "success", "steps", "seconds", "latency_ms", "error", "video",
    "tags", "progress", "note",
)  # fmt: skip


@dataclass(frozen=True)
class EpisodeRow:
    """One episode: its verdict (None: unlabelled, or not run to the end), its steps, its
    wall time and its mean policy latency; `video` the file or link of its video, if any;
    what its operator's latest label said besides the verdict: failure `tags` (a column of
    them joined by "; "), `progress` (0-100) and a `note`."""

    index: int
    seed: int
    success: bool | None
    steps: int
    seconds: float
    latency_ms: float
    error: str | None = None
    video: str | None = None
    tags: tuple[str, ...] = ()
    progress: int | None = None
    note: str | None = None

    def values(self) -> dict[str, Any]:
        """The row by `EPISODE_COLUMNS`."""
        row = {name: getattr(self, name) for name in EPISODE_COLUMNS}
        return {**row, "tags": "; ".join(self.tags)}


@dataclass(frozen=True)
class RunRecord:
    """One run: `settings` (agent, epoch, task, seed, episodes asked, horizon, the plan as
    JSON under "plan"), its episodes in index order, the early-stopping summary when a rule
    was given, and the local video files a tracker may upload (at most `MAX_VIDEOS`).

    `robustness` holds a robustness run's rows (one per perturbation level) when the run
    is one; trackers log them and the report shows them as a table.
    """

    name: str
    settings: Mapping[str, Any]
    episodes: tuple[EpisodeRow, ...]
    early_stop: Mapping[str, Any] | None = None
    videos: tuple[Path, ...] = ()
    robustness: tuple[Mapping[str, Any], ...] = ()
    stats: Mapping[str, Any] = field(default_factory=dict)  # the run's averaged stats

    @property
    def epoch(self) -> int | None:
        epoch = self.settings.get("epoch")
        return None if epoch is None else int(epoch)

    @property
    def rate(self) -> Rate:
        """The success rate of the episodes with a verdict."""
        return Rate.of(bool(e.success) for e in self.episodes if e.success is not None)

    def summary(self) -> dict[str, float]:
        """The run's figures, by metric name (what a tracker logs once per run)."""
        rate = self.rate
        lo, hi = rate.ci95
        latencies = [e.latency_ms for e in self.episodes if e.steps]
        return {
            "success_rate": rate.success_rate,
            "success_rate_ci95_low": lo,
            "success_rate_ci95_high": hi,
            "episodes": float(len(self.episodes)),
            "successes": float(rate.successes),
            "mean_steps": _mean([float(e.steps) for e in self.episodes]),
            "mean_seconds": _mean([e.seconds for e in self.episodes]),
            "mean_latency_ms": _mean(latencies),
        }

    def flat_settings(self) -> dict[str, str | int | float | bool]:
        """The settings as flat scalars (the plan's keys under "plan."), for a tracker's
        parameters; a list or an object is its JSON text."""
        import json

        out: dict[str, str | int | float | bool] = {}

        def put(key: str, value: Any) -> None:
            if isinstance(value, Mapping) and key == "plan":
                for name, each in value.items():
                    put(f"plan.{name}", each)
            elif value is None or isinstance(value, str | int | float | bool):
                out[key] = "" if value is None else value
            else:
                out[key] = json.dumps(value, sort_keys=True, default=str)

        for key, value in self.settings.items():
            put(key, value)
        return out

    def episode_series(self) -> list[tuple[int, dict[str, float]]]:
        """Each episode's figures by series name (`episode/success`, `episode/steps`,
        `episode/seconds`, `episode/latency_ms`), with its index as the step; an episode
        without a verdict has no success point."""
        out = []
        for e in self.episodes:
            point = {
                "episode/steps": float(e.steps),
                "episode/seconds": e.seconds,
                "episode/latency_ms": e.latency_ms,
            }
            if e.success is not None:
                point["episode/success"] = float(e.success)
            out.append((e.index, point))
        return out

    def markdown_table(self) -> str:
        """The episodes as a Markdown table (for a tracker's text panel)."""
        return markdown_rows([e.values() for e in self.episodes], EPISODE_COLUMNS)

    def csv_text(self) -> str:
        """The episodes as CSV, a header of `EPISODE_COLUMNS` and a row per episode."""
        return csv_table([e.values() for e in self.episodes], EPISODE_COLUMNS)


@dataclass(frozen=True)
class SweepRecord:
    """A checkpoint sweep: one run per checkpoint, in evaluation order, each keyed by its
    epoch (`step_of`)."""

    name: str
    points: tuple[RunRecord, ...]
    best: str | None = None  # the best point's agent
    comparison: Mapping[str, Any] | None = None  # the paired test of the best and runner-up

    def step_of(self, position: int) -> int:
        """The step a point is logged at: its epoch, else its position in the sweep."""
        epoch = self.points[position].epoch
        return position if epoch is None else epoch

    def point_rows(self) -> list[dict[str, Any]]:
        """A row per checkpoint: its agent, epoch, step, successes, episodes, rate and
        interval, and whether it is the best."""
        rows = []
        for position, point in enumerate(self.points):
            lo, hi = point.rate.ci95
            rows.append(
                {
                    "agent": point.settings.get("agent"),
                    "epoch": point.epoch,
                    "step": self.step_of(position),
                    "successes": point.rate.successes,
                    "episodes": point.rate.n,
                    "success_rate": point.rate.success_rate,
                    "ci95_low": lo,
                    "ci95_high": hi,
                    "best": point.settings.get("agent") == self.best,
                }
            )
        return rows

    def markdown_table(self) -> str:
        rows = self.point_rows()
        return markdown_rows(rows, list(rows[0]) if rows else [])

    def csv_text(self) -> str:
        """Every point's episodes as CSV, each row led by its agent and epoch."""
        columns = ("agent", "epoch", *EPISODE_COLUMNS)
        rows = [
            {"agent": p.settings.get("agent"), "epoch": p.epoch, **e.values()}
            for p in self.points
            for e in p.episodes
        ]
        return csv_table(rows, columns)


def run_name(agent: str, *, seed: int | None = None) -> str:
    """A run's name for a tracker: the agent's file stem (or name), and its seed."""
    stem = Path(agent).stem if agent.endswith((".pth", ".pt", ".ckpt")) else agent
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("_") or "run"
    return stem if seed is None else f"{stem}-seed{seed}"


def record_of_result(result: EvalResult, *, name: str | None = None) -> RunRecord:
    """The record of an `evaluate` run (`name`: the run's name at the tracker)."""
    from dexdash.rollout.sweep import checkpoint_epoch

    spec, plan = result.spec, result.plan
    videos = {_index_of(p): p for p in result.episode_videos}
    rows = tuple(
        EpisodeRow(
            index=s.index,
            seed=s.seed,
            success=None if s.unlabelled else bool(s.success),
            steps=s.horizon,
            seconds=s.time_s,
            latency_ms=s.policy_latency_mean_s * 1000.0,
            error=s.error,
            video=None if s.index not in videos else str(videos[s.index]),
        )
        for s in result.episodes
    )
    settings = {
        "agent": spec.agent,
        "epoch": checkpoint_epoch(spec.agent),
        "algo": result.info.algo_name,
        "task": plan.task,
        "seed": result.seed,
        "n_rollouts": spec.n_rollouts,
        "horizon": result.horizon,
        "plan": plan.to_json(),
    }
    stats = {k: v for k, v in result.stats.items() if k != "episodes"}
    return RunRecord(
        name=name or run_name(spec.agent, seed=result.seed),
        settings=settings,
        episodes=rows,
        early_stop=result.stats.get("Early_Stop"),
        videos=tuple(result.episode_videos[:MAX_VIDEOS]),
        stats=stats,
    )


def record_of_sweep(sweep: SweepResult, *, name: str | None = None) -> SweepRecord:
    """The record of a `run_sweep`: a run record per checkpoint, with its epoch."""
    points = tuple(_with_epoch(record_of_result(p.result), p.epoch) for p in sweep.points)
    return SweepRecord(
        name=name or f"sweep-seed{sweep.seed}",
        points=points,
        best=sweep.best.agent,
        comparison=sweep.verdict.comparison(),
    )


def _with_epoch(record: RunRecord, epoch: int | None) -> RunRecord:
    from dataclasses import replace

    return replace(record, settings={**record.settings, "epoch": epoch})


def _index_of(video: Path) -> int:
    """The episode index of `episode_0007.mp4`."""
    found = re.search(r"(\d+)$", video.stem)
    return int(found.group(1)) if found else -1


def _mean(values: Sequence[float]) -> float:
    return float(sum(values) / len(values)) if values else 0.0


def markdown_rows(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> str:
    """`rows` as a Markdown table of `columns` (for a tracker's text panel)."""

    def cell(value: Any) -> str:
        text = "" if value is None else f"{value:.4g}" if isinstance(value, float) else str(value)
        return text.replace("|", "\\|").replace("\n", " ")[:200]

    lines = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    lines += ["| " + " | ".join(cell(row.get(c)) for c in columns) + " |" for row in rows]
    return "\n".join(lines)


def csv_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> str:
    """`rows` as CSV: a header of `columns`, a row each (None: empty)."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if row.get(k) is None else row[k] for k in columns})
    return out.getvalue()
