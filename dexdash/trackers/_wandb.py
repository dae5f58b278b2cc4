"""`wandb:PROJECT`: a W&B run of PROJECT, or with `--wandb_run_path ENTITY/PROJECT/RUN_ID`
that run resumed (a training run). `WANDB_MODE=offline` is honoured as wandb honours it:
the run is written under `wandb/offline-run-*` (or `$WANDB_DIR`) for `wandb sync`; a resumed
run offline is a further offline run with the run's id (wandb resumes only online), which
`wandb sync --id RUN_ID` uploads into the run after its earlier parts.

The episode series are plotted against `episode/index`, the run's figures against `epoch`
(`define_metric`), so that a sweep's points read as a curve over training.
"""

from __future__ import annotations

from typing import Any

from dexdash.errors import SpecError
from dexdash.trackers.record import EPISODE_COLUMNS, RunRecord, SweepRecord
from dexdash.trackers.robustness import robustness_metrics, shown_rows
from dexdash.trackers.tracker import TrackerSettings


class WandbTracker:
    """One W&B run, finished on close."""

    def __init__(self, project: str, settings: TrackerSettings, *, name: str) -> None:
        import wandb

        kwargs: dict[str, Any] = {"project": project, "name": name, "job_type": "eval"}
        if settings.wandb_run_path is not None:
            parts = settings.wandb_run_path.split("/")
            if len(parts) != 3 or not all(parts):
                raise SpecError(
                    f"--wandb_run_path {settings.wandb_run_path!r}: expected ENTITY/PROJECT/RUN_ID"
                )
            entity, run_project, run_id = parts
            kwargs.update(entity=entity, project=run_project, id=run_id, resume="allow")
            del kwargs["name"], kwargs["job_type"]  # a resumed run keeps its own
        self.run = wandb.init(reinit="create_new", **kwargs)
        self.run.define_metric("episode/index")
        self.run.define_metric("episode/*", step_metric="episode/index")
        self.run.define_metric("epoch")
        self.run.define_metric("eval/*", step_metric="epoch")
        self.run.define_metric("robustness/*", step_metric="epoch")

    def log_run(self, run: RunRecord) -> None:
        import wandb

        self.run.config.update({"eval": run.flat_settings()}, allow_val_change=True)
        for index, point in run.episode_series():
            self.run.log({"episode/index": index, **point})
        epoch = run.epoch or 0
        self.run.log({"epoch": epoch, **{f"eval/{k}": v for k, v in run.summary().items()}})
        table = wandb.Table(
            columns=list[str | int](EPISODE_COLUMNS),
            data=[[e.values()[c] for c in EPISODE_COLUMNS] for e in run.episodes],
        )
        media: dict[str, Any] = {"eval/episodes": table}
        for video in run.videos:
            media[f"videos/{video.stem}"] = wandb.Video(str(video), format="mp4")
        self.run.log(media)
        if run.early_stop is not None:
            self.run.summary["early_stop"] = dict(run.early_stop)
        if run.robustness:
            self.run.log({"epoch": epoch, **robustness_metrics(run.robustness)})
            shown = shown_rows(run.robustness)
            columns: list[str | int] = list(shown[0])
            table = wandb.Table(columns=columns, data=[list(r.values()) for r in shown])
            self.run.log({"eval/robustness": table})
            self.run.summary["robustness"] = [dict(row) for row in run.robustness]

    def log_sweep(self, sweep: SweepRecord) -> None:
        import wandb

        for position, point in enumerate(sweep.points):
            summary = {f"eval/{k}": v for k, v in point.summary().items()}
            self.run.log({"epoch": sweep.step_of(position), **summary})
        rows = sweep.point_rows()
        columns: list[str | int] = list(rows[0]) if rows else []
        self.run.log(
            {"eval/sweep": wandb.Table(columns=columns, data=[list(r.values()) for r in rows])}
        )
        if sweep.comparison is not None:
            self.run.summary["paired_test"] = dict(sweep.comparison)

    def close(self) -> None:
        self.run.finish()


def open_destination(target: str, settings: TrackerSettings, *, name: str) -> WandbTracker:
    return WandbTracker(target, settings, name=name)
