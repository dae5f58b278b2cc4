"""`log_run` and `log_sweep`: a record sent to each of its destinations in turn (each
opened, written and closed), what `dexdash eval --log_to` and the server's trackers call."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

from dexdash.trackers.destination import Destination
from dexdash.trackers.tracker import TrackerSettings, open_tracker

if TYPE_CHECKING:
    from dexdash.trackers.record import RunRecord, SweepRecord

__all__ = ["log_run", "log_sweep"]


def log_run(
    run: RunRecord, destinations: Iterable[str | Destination], settings: TrackerSettings
) -> None:
    """Log `run` to every destination (`"tensorboard:DIR"`, ...)."""
    _log(run, destinations, settings)


def log_sweep(
    sweep: SweepRecord, destinations: Iterable[str | Destination], settings: TrackerSettings
) -> None:
    """Log `sweep` (one entry per checkpoint, by epoch) to every destination."""
    _log(sweep, destinations, settings)


def _log(
    record: RunRecord | SweepRecord,
    destinations: Iterable[str | Destination],
    settings: TrackerSettings,
) -> None:
    from dexdash.trackers.record import SweepRecord

    for each in destinations:
        destination = each if isinstance(each, Destination) else Destination.parse(each)
        tracker = open_tracker(destination, settings, name=record.name)
        try:
            if isinstance(record, SweepRecord):
                tracker.log_sweep(record)
            else:
                tracker.log_run(record)
        finally:
            tracker.close()
