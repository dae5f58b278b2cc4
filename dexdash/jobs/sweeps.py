"""Sweeps in the store: several agents' jobs made in one transaction, kept together
(`store.sweeps`, a `dexdash.jobs.groups.JobGroups`).

A sweep is its jobs (one per agent, the same spec and seeds) in the order of training
epochs, each with the agent as the user named it and its epoch when the checkpoint says
it. What the jobs did is read from them (`dexdash.api.routes.sweeps`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from dexdash.jobs.errors import UnknownSweepError
from dexdash.jobs.groups import GroupRow, JobGroups
from dexdash.jobs.records import JOB_ACTIVE, NewJob, check_int

if TYPE_CHECKING:
    from dexdash.jobs.db import Database

__all__ = ["SweepMember", "SweepRow", "Sweeps", "group_status"]


def group_status(statuses: Sequence[str]) -> str:
    """The status of a group of jobs (a sweep, a duel, a robustness run) from its jobs':
    queued until one starts, running while any is active, then failed or cancelled if any
    was, else completed."""
    if all(s == "queued" for s in statuses):
        return "queued"
    if any(s in JOB_ACTIVE for s in statuses):
        return "running"
    for final in ("failed", "cancelled"):
        if final in statuses:
            return final
    return "completed"


@dataclass(frozen=True)
class SweepMember:
    """One agent of a sweep: its job, its name as given, its training epoch (if known)."""

    job_id: str
    agent: str
    epoch: int | None


SweepRow = GroupRow[SweepMember]


class Sweeps:
    """The sweeps table of the store `db` (`Store.sweeps`): `get`, `list` and `count` as
    every group's."""

    def __init__(self, db: Database) -> None:
        self._groups = JobGroups(db, table="sweeps", member=SweepMember, unknown=UnknownSweepError)
        self.get, self.list, self.count = self._groups.get, self._groups.list, self._groups.count

    def create(self, jobs: Sequence[tuple[NewJob, str, int | None]]) -> SweepRow:
        """Store a sweep of `jobs` ((job, agent, epoch), in order) and every job with its
        episodes in one transaction: all of it, or nothing."""
        if len(jobs) < 2:
            raise ValueError(f"a sweep needs two or more jobs; got {len(jobs)}")
        members = []
        for job, agent, epoch in jobs:
            epoch = None if epoch is None else check_int("epoch", epoch, low=0)
            members.append((job, {"agent": str(agent), "epoch": epoch}))
        return self._groups.create(members)
