"""Robustness runs in the store: the control's job and one job per factor level, made in
one transaction (`store.robustness`, a `dexdash.jobs.groups.JobGroups`).

Each member is a job and the level it runs (`factor` None: the control); every job has the
same spec and seeds but its `perturb`. What the jobs did is read from them
(`dexdash.api.routes.robustness`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from dexdash.jobs.errors import UnknownRobustnessError
from dexdash.jobs.groups import GroupRow, JobGroups
from dexdash.jobs.records import NewJob

if TYPE_CHECKING:
    from dexdash.jobs.db import Database

__all__ = ["RobustnessMember", "RobustnessRow", "RobustnessRuns"]


@dataclass(frozen=True)
class RobustnessMember:
    """One run of a robustness run: its job and its factor level (None, None: the control)."""

    job_id: str
    factor: str | None
    level: Any

    @property
    def control(self) -> bool:
        return self.factor is None


RobustnessRow = GroupRow[RobustnessMember]


class RobustnessRuns:
    """The robustness table of the store `db` (`Store.robustness`): `get`, `list` and
    `count` as every group's."""

    def __init__(self, db: Database) -> None:
        self._groups = JobGroups(
            db, table="robustness", member=RobustnessMember, unknown=UnknownRobustnessError
        )
        self.get, self.list, self.count = self._groups.get, self._groups.list, self._groups.count

    def create(self, control: NewJob, levels: Sequence[tuple[NewJob, str, Any]]) -> RobustnessRow:
        """Store the control's job and each level's ((job, factor, level), in order), every
        job with its episodes, in one transaction: all of it, or nothing."""
        if not levels:
            raise ValueError("a robustness run needs one factor level or more")
        members: list[tuple[NewJob, dict[str, Any]]] = [(control, {"factor": None, "level": None})]
        members += [(job, {"factor": str(f), "level": level}) for job, f, level in levels]
        return self._groups.create(members)
