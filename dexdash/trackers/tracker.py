"""The `Tracker` protocol, what each destination's module provides, and `open_tracker`, the
one place that picks a module by the destination's kind."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from dexdash.trackers.destination import TRACKER_OPTIONS, Destination

if TYPE_CHECKING:
    from dexdash.trackers.record import RunRecord, SweepRecord

__all__ = ["Tracker", "TrackerSettings", "open_tracker"]

# The module of each kind of destination (`dexdash.trackers._<kind>`), imported when opened.
_MODULES = {
    "tensorboard": "dexdash.trackers._tensorboard",
    "mlflow": "dexdash.trackers._mlflow",
    "wandb": "dexdash.trackers._wandb",
}


@dataclass(frozen=True)
class TrackerSettings:
    """The trackers' own options (`--mlflow_experiment`, `--mlflow_run_id`,
    `--wandb_run_path`): None where not given."""

    mlflow_experiment: str | None = None
    mlflow_run_id: str | None = None
    wandb_run_path: str | None = None

    @classmethod
    def of(cls, options: Any) -> TrackerSettings:
        """The settings of an `EvalSpec` (or any object with those attributes)."""
        return cls(**{name: getattr(options, name, None) for name in TRACKER_OPTIONS})


class Tracker(Protocol):
    """One open destination: logs runs and sweeps, then is closed.

    `log_run` logs the settings, a step series per episode figure (success, steps,
    seconds, latency; the step is the episode index), the episode table, the success rate
    with its interval (at the run's epoch), the early-stopping summary, robustness rows and
    a few videos. `log_sweep` logs one entry per checkpoint at its epoch, so that the
    success rate reads as a curve over training, and the sweep's table.
    """

    def log_run(self, run: RunRecord) -> None: ...

    def log_sweep(self, sweep: SweepRecord) -> None: ...

    def close(self) -> None: ...


def open_tracker(destination: Destination, settings: TrackerSettings, *, name: str) -> Tracker:
    """The tracker of `destination`, for a run (or sweep) called `name`."""
    module = importlib.import_module(_MODULES[destination.kind])
    tracker: Tracker = module.open_destination(destination.target, settings, name=name)
    return tracker
