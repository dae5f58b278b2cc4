"""What `dexdash report` reads: the JSON of `dexdash eval --json_path`, a single run's stats
(its per-episode table under "episodes"), a sweep's (a row per agent, each with its
episodes) or a robustness run's (the levels' table, every run's episodes), and the episode
videos beside a single run when asked (`--videos DIR`: the `--per_episode_video`
directory)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from dexdash.errors import DexdashError
from dexdash.trackers.record import EpisodeRow, RunRecord, SweepRecord
from dexdash.trackers.robustness import RobustnessRecord

__all__ = ["record_of_json", "record_of_stats_json"]

_KINDS = (
    "give the JSON of a `dexdash eval --json_path` run (one agent's, a sweep's or a "
    "robustness run's), or a server's job (--server URL --job ID), sweep (--server URL "
    "--sweep ID) or robustness run (--server URL --robustness ID)"
)


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DexdashError(f"{path}: cannot read it as JSON: {exc}") from None


def _episodes(rows: Sequence[Mapping[str, Any]], videos: Path | None) -> tuple[EpisodeRow, ...]:
    out = []
    for row in rows:
        index = int(row["index"])
        video = None if videos is None else videos / f"episode_{index:04d}.mp4"
        out.append(
            EpisodeRow(
                index=index,
                seed=int(row["seed"]),
                success=row.get("success"),
                steps=int(row.get("steps", 0)),
                seconds=float(row.get("seconds", 0.0)),
                latency_ms=0.0,  # the table has each run's latency, not each episode's
                error=row.get("error"),
                video=None if video is None or not video.is_file() else str(video),
            )
        )
    return tuple(out)


def record_of_json(
    path: Path, *, videos: Path | None = None
) -> RunRecord | SweepRecord | RobustnessRecord:
    """The run, sweep or robustness run of an eval JSON, by what it holds; DexdashError for
    any other file, saying which are taken."""
    data = _read(path)
    if isinstance(data, dict) and isinstance(data.get("agents"), list):
        return _sweep(path, data)
    if isinstance(data, dict) and isinstance(data.get("rows"), list) and "control" in data:
        return _robustness(path, data)
    return record_of_stats_json(path, videos=videos)


def record_of_stats_json(path: Path, *, videos: Path | None = None) -> RunRecord:
    """The run of a single run's stats JSON; DexdashError when it is no such file (a rate
    measurement, an older sweep's JSON without episodes), saying which are."""
    stats = _read(path)
    if not isinstance(stats, dict) or not isinstance(stats.get("episodes"), list):
        raise DexdashError(f"{path} holds no per-episode table ('episodes'): {_KINDS}")
    settings = {
        "file": str(path),
        "episodes": stats.get("Num_Episode"),
        "mean policy latency (ms)": 1000.0 * float(stats.get("Policy_Latency_Mean_s", 0.0)),
        "control rate (Hz)": stats.get("Control_Rate_Hz"),
    }
    return RunRecord(
        name=path.stem,
        settings=settings,
        episodes=_episodes(stats["episodes"], videos),
        early_stop=stats.get("Early_Stop"),
        stats={k: v for k, v in stats.items() if k != "episodes"},
    )


def _sweep(path: Path, data: Mapping[str, Any]) -> SweepRecord:
    points = []
    for row in data["agents"]:
        if not isinstance(row.get("episodes"), list):
            raise DexdashError(f"{path}: a sweep's JSON without per-episode rows: {_KINDS}")
        settings = {"agent": row.get("agent"), "epoch": row.get("epoch"), "seed": data.get("seed")}
        episodes = _episodes(row["episodes"], None)
        points.append(RunRecord(name=str(row.get("agent")), settings=settings, episodes=episodes))
    best = data.get("best") or {}
    return SweepRecord(
        name=path.stem,
        points=tuple(points),
        best=best.get("agent"),
        comparison=data.get("paired_test", data.get("comparison")),  # local, a server's
    )


def _robustness(path: Path, data: Mapping[str, Any]) -> RobustnessRecord:
    episodes = data.get("episodes")
    if not isinstance(episodes, list):
        raise DexdashError(f"{path}: a robustness run's JSON without per-episode rows: {_KINDS}")
    settings = {"file": str(path), "seed": data.get("seed")}

    def run(factor: Any, level: Any, name: str) -> RunRecord:
        rows = [e for e in episodes if e.get("factor") == factor and e.get("level") == level]
        return RunRecord(name=name, settings=settings, episodes=_episodes(rows, None))

    levels = tuple(
        (str(row["factor"]), row["level"], run(row["factor"], row["level"], path.stem))
        for row in data["rows"]
    )
    control = replace(run(None, None, path.stem), robustness=tuple(data["rows"]))
    return RobustnessRecord(run=control, levels=levels)
