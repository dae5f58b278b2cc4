"""A server job, a sweep of jobs or a robustness run of jobs, as the record that trackers,
reports and CSV tables read (`dexdash.trackers.record`, `dexdash.trackers.robustness`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from dexdash.trackers.record import MAX_VIDEOS, EpisodeRow, RunRecord, SweepRecord
from dexdash.trackers.robustness import RobustnessRecord

if TYPE_CHECKING:
    from dexdash.jobs import JobRow
    from dexdash.jobs.robustness import RobustnessRow
    from dexdash.jobs.store import Store
    from dexdash.jobs.sweeps import SweepRow
    from dexdash.stats.robustness import RobustnessTable

__all__ = [
    "record_of_job",
    "record_of_robustness_jobs",
    "record_of_sweep_jobs",
    "robustness_table_of",
]


def record_of_job(store: Store, job: JobRow, runs_dir: Path) -> RunRecord:
    """A server job as a `RunRecord`: its completed episodes (their verdicts; each video
    by its artifact name, `videos/episode_0000.mp4`), its plan as the settings, its
    early-stopping state, and the first of its videos' files under `runs_dir`."""
    from dexdash.jobs.artifacts import job_stats
    from dexdash.rollout.sweep import checkpoint_epoch

    plan = job.plan
    rows = []
    for e in store.episodes(job.id, status="completed"):
        stats = e.stats or {}
        video = e.artifacts.get("video")
        latest = e.label_history[-1] if e.label_history else None
        rows.append(
            EpisodeRow(
                index=e.index,
                seed=e.seed,
                success=e.verdict,
                steps=int(stats.get("steps", 0)),
                seconds=float(stats.get("seconds", 0.0)),
                latency_ms=float(stats.get("policy_latency_mean_s", 0.0)) * 1000.0,
                error=e.error,
                video=video,
                tags=() if latest is None else latest.tags,
                progress=None if latest is None else latest.progress,
                note=None if latest is None else latest.note,
            )
        )
    stats = job_stats(store, job.id) or {}
    settings = {
        "job": job.id,
        "agent": plan.agent_name,
        "epoch": checkpoint_epoch(plan.agent),
        "algo": plan.algo_name,
        "task": plan.task,
        "seed": plan.seed,
        "n_rollouts": plan.n_rollouts,
        "horizon": plan.horizon,
        "status": job.status,
        "plan": plan.to_json(),
    }
    job_dir = runs_dir / job.id
    videos = [job_dir / r.video for r in rows if r.video and (job_dir / r.video).is_file()]
    return RunRecord(
        name=job.id,
        settings=settings,
        episodes=tuple(rows),
        early_stop=stats.get("Early_Stop"),
        videos=tuple(videos[:MAX_VIDEOS]),
        stats={k: v for k, v in stats.items() if k != "episodes"},
    )


def record_of_sweep_jobs(store: Store, sweep: SweepRow, runs_dir: Path) -> SweepRecord:
    """A server sweep: a record per member job, with the member's agent and epoch."""
    from dataclasses import replace

    from dexdash.stats.sweep import Standing, judge

    points = []
    for member in sweep.members:
        record = record_of_job(store, store.get_job(member.job_id), runs_dir)
        settings = {**record.settings, "agent": member.agent, "epoch": member.epoch}
        points.append(replace(record, settings=settings))
    verdict = judge([Standing(m.agent, m.epoch, store.verdicts(m.job_id)) for m in sweep.members])
    return SweepRecord(
        name=sweep.id,
        points=tuple(points),
        best=None if verdict is None else verdict.best.agent,
        comparison=None if verdict is None else verdict.comparison(),
    )


def robustness_table_of(store: Store, run: RobustnessRow) -> RobustnessTable:
    """The run's table as its jobs are now: each level's completed episodes against the
    control's (`dexdash.stats.robustness.robustness_table`)."""
    from dexdash.stats.robustness import robustness_table

    control, *levels = run.members
    return robustness_table(
        store.verdicts(control.job_id),
        [(str(m.factor), m.level, store.verdicts(m.job_id)) for m in levels],
    )


def record_of_robustness_jobs(store: Store, run: RobustnessRow, runs_dir: Path) -> RobustnessRecord:
    """A server robustness run: the control's job with a row per level (each with its
    job's id), and a record per level's job."""
    from dataclasses import replace

    control, *levels = run.members
    table = robustness_table_of(store, run).to_json()
    rows = tuple(
        {**row, "job_id": member.job_id} for member, row in zip(levels, table["rows"], strict=True)
    )
    record = record_of_job(store, store.get_job(control.job_id), runs_dir)
    settings = {**record.settings, "robustness": run.id}
    return RobustnessRecord(
        run=replace(record, name=run.id, settings=settings, robustness=rows),
        levels=tuple(
            (str(m.factor), m.level, record_of_job(store, store.get_job(m.job_id), runs_dir))
            for m in levels
        ),
    )
