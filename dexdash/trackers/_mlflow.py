"""`mlflow:TRACKING_URI`: a run of the experiment `--mlflow_experiment` (default "dexdash"),
or, with `--mlflow_run_id`, the existing run given (a training run: the evaluation's success
rate lands beside its losses, at the checkpoint's epoch). Written with `MlflowClient`, so
that nothing is set process-wide (no active run, no global tracking URI)."""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from dexdash.trackers.record import EPISODE_COLUMNS, RunRecord, SweepRecord
from dexdash.trackers.robustness import robustness_metrics
from dexdash.trackers.tracker import TrackerSettings

DEFAULT_EXPERIMENT = "dexdash"
MAX_PARAM_LENGTH = 6000  # MLflow's limit on a parameter's value
BATCH = 1000  # MLflow's limit on metrics per log_batch call


class MlflowTracker:
    """One MLflow run: created (and ended) here, or an existing one written into."""

    def __init__(self, tracking_uri: str, settings: TrackerSettings, *, name: str) -> None:
        from mlflow.tracking import MlflowClient

        self.client = MlflowClient(tracking_uri=tracking_uri)
        self.owned = settings.mlflow_run_id is None
        if settings.mlflow_run_id is None:
            experiment = settings.mlflow_experiment or DEFAULT_EXPERIMENT
            found = self.client.get_experiment_by_name(experiment)
            experiment_id = (
                found.experiment_id if found else self.client.create_experiment(experiment)
            )
            run = self.client.create_run(experiment_id, run_name=name, tags={"dexdash": "eval"})
        else:
            run = self.client.get_run(settings.mlflow_run_id)
        self.run_id: str = run.info.run_id
        self.name = name

    def log_run(self, run: RunRecord) -> None:
        step = run.epoch or 0
        prefix = "" if self.owned else f"eval/{run.name}/"
        self._artifact_json(f"{prefix}settings.json", run.settings)
        if self.owned:  # a training run's parameters are its own, and immutable
            self._params(run.flat_settings())
        series = [
            (key, value, index)
            for index, point in run.episode_series()
            for key, value in point.items()
        ]
        if self.owned:
            self._metrics(series)
        self._metrics((f"eval/{k}", v, step) for k, v in run.summary().items())
        self.client.log_table(
            self.run_id,
            data={c: [e.values()[c] for e in run.episodes] for c in EPISODE_COLUMNS},
            artifact_file=f"{prefix}episodes.json",
        )
        if run.early_stop is not None:
            self._artifact_json(f"{prefix}early_stop.json", run.early_stop)
            decided = run.early_stop.get("decided")
            self.client.set_tag(self.run_id, "early_stop.decided", str(decided))
        if run.robustness:
            self._metrics((k, v, step) for k, v in robustness_metrics(run.robustness).items())
            self._artifact_json(f"{prefix}robustness.json", list(run.robustness))
        for video in run.videos:
            self.client.log_artifact(self.run_id, str(video), f"{prefix}videos")

    def log_sweep(self, sweep: SweepRecord) -> None:
        series = [
            (f"eval/{key}", value, sweep.step_of(position))
            for position, point in enumerate(sweep.points)
            for key, value in point.summary().items()
        ]
        self._metrics(series)
        self._artifact_json(
            "sweep.json", {"points": sweep.point_rows(), "paired_test": sweep.comparison}
        )

    def close(self) -> None:
        if self.owned:
            self.client.set_terminated(self.run_id)

    def _params(self, params: dict[str, Any]) -> None:
        from mlflow.entities import Param

        entries = [Param(k, str(v)[:MAX_PARAM_LENGTH]) for k, v in params.items()]
        for start in range(0, len(entries), 100):
            self.client.log_batch(self.run_id, params=entries[start : start + 100])

    def _metrics(self, series: Iterable[tuple[str, float, int]]) -> None:
        from mlflow.entities import Metric

        now_ms = int(time.time() * 1000)
        entries = [Metric(key, float(value), now_ms, int(step)) for key, value, step in series]
        for start in range(0, len(entries), BATCH):
            self.client.log_batch(self.run_id, metrics=entries[start : start + BATCH])

    def _artifact_json(self, artifact_file: str, value: Any) -> None:
        with tempfile.TemporaryDirectory(prefix="dexdash-mlflow-") as tmp:
            path = Path(tmp) / Path(artifact_file).name
            path.write_text(json.dumps(value, indent=2, sort_keys=True, default=str))
            folder = str(Path(artifact_file).parent)
            self.client.log_artifact(self.run_id, str(path), None if folder == "." else folder)


def open_destination(target: str, settings: TrackerSettings, *, name: str) -> MlflowTracker:
    return MlflowTracker(target, settings, name=name)
