"""The routes every group of jobs has (a sweep, a robustness run, a duel), added to its
router by `add_group_routes`: the groups, newest first (`GET ""`), one group now
(`GET /{id}`), and cancelling its unfinished jobs, keeping what finished (`DELETE /{id}`).

A group's router says how its routes are named, where its groups are in the store and how
one reads over HTTP (`GroupRoutes`). Creating a group is its own route; each checks its
jobs with `prepare_group` (all of them, before anything is stored).
"""

import inspect
import secrets
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Annotated, Protocol, TypeVar

from fastapi import APIRouter, Path, Query
from pydantic import BaseModel

from dexdash.api.core import ServerCore
from dexdash.api.deps import StoreDep, TrustedDep
from dexdash.api.schemas import ErrorPublic, JobCreate
from dexdash.api.settings import Settings
from dexdash.api.submit import PreparedJob, resolve_job
from dexdash.jobs.records import JobRow
from dexdash.jobs.store import Store
from dexdash.jobs.sweeps import group_status

__all__ = ["GroupJobs", "GroupRoutes", "add_group_routes", "cancel_unfinished", "prepare_group"]

_ERRORS: dict[int | str, dict[str, object]] = {404: {"model": ErrorPublic}}


class Group(Protocol):
    @property
    def job_ids(self) -> Sequence[str]: ...


G = TypeVar("G", bound=Group)


class GroupTable(Protocol[G]):
    """The groups of one kind in the store: `store.sweeps`, `store.robustness`, `store.duels`."""

    def get(self, group_id: str) -> G: ...

    def list(self, *, limit: int = ..., offset: int = ...) -> list[G]: ...

    def count(self) -> int: ...


@dataclass(frozen=True)
class GroupRoutes:
    """How a group's routes are named: `list_<plural>`, `get_<noun>`, `cancel_<noun>`, with
    its id's path parameter `id_name`; what they return: a group (`model`, whose docstring
    describes `GET /{id}`) or a page of them (`page`, whose docstring describes the list)."""

    noun: str
    plural: str
    id_name: str
    model: type[BaseModel]
    page: type[BaseModel]


async def prepare_group(
    core: ServerCore,
    settings: Settings,
    seed: int | None,
    jobs: Callable[[int], Iterable[JobCreate]],
) -> list[PreparedJob]:
    """Check a new group's jobs, `jobs(seed)` (the request's seed, or one drawn now: every
    job runs the same seeds), in order, as `POST /api/jobs` checks one; nothing is stored.
    The first that fails raises (a 422 naming it); a server that takes no work raises
    before any is checked."""
    core.check_takes_work()
    seed = seed if seed is not None else secrets.randbits(31)
    prepared = []
    for body in jobs(seed):
        prepared.append(
            await resolve_job(core.store, body, settings=settings, resolver=core.resolver)
        )
    return prepared


@dataclass(frozen=True)
class GroupJobs:
    """A group's jobs as they are now, by id in the group's order."""

    jobs: dict[str, JobRow]

    @classmethod
    def read(cls, store: Store, group: Group) -> "GroupJobs":
        return cls({job_id: store.get_job(job_id) for job_id in group.job_ids})

    @property
    def status(self) -> str:
        return group_status([job.status for job in self.jobs.values()])

    @property
    def seed(self) -> int | None:
        """The base seed every job runs (None if they differ)."""
        seeds = {job.plan.seed for job in self.jobs.values()}
        return seeds.pop() if len(seeds) == 1 else None


def cancel_unfinished(store: Store, job_ids: Sequence[str]) -> None:
    """Cancel a group's jobs that have not finished (what finished is kept)."""
    for job_id in job_ids:
        if not store.get_job(job_id).finished:
            store.cancel_job(job_id)


def add_group_routes(
    router: APIRouter,
    routes: GroupRoutes,
    *,
    table: Callable[[Store], GroupTable[G]],
    public: Callable[..., BaseModel],
    mark_cancelled: Callable[[Store, str], G] | None = None,
) -> None:
    """Add the list, get and cancel routes of the groups in `table(store)` to `router`;
    `public(store, group, trusted=...)` is a group as the API returns it. A group that
    records its own cancelling (a duel: its pairs wait for no more answers) is marked by
    `mark_cancelled(store, id)` before its jobs are cancelled."""
    # Real annotations (no `from __future__ import annotations` here): FastAPI reads them
    # from the functions, and the id's is made here, with the group's own parameter name.
    GroupId = Annotated[str, Path(alias=routes.id_name)]

    def list_groups(
        store: StoreDep,
        trusted: TrustedDep,
        limit: Annotated[int, Query(ge=1, le=200)] = 20,
        offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
    ) -> BaseModel:
        groups = table(store).list(limit=limit, offset=offset)
        data = [public(store, g, trusted=trusted) for g in groups]
        return routes.page(data=data, count=table(store).count())

    def get_group(group_id: GroupId, store: StoreDep, trusted: TrustedDep) -> BaseModel:
        return public(store, table(store).get(group_id), trusted=trusted)

    def cancel_group(group_id: GroupId, store: StoreDep) -> BaseModel:
        """Cancel the group's unfinished jobs (what finished is kept)."""
        if mark_cancelled is None:
            group = table(store).get(group_id)
        else:
            group = mark_cancelled(store, group_id)
        cancel_unfinished(store, group.job_ids)
        return public(store, group, trusted=True)

    one = f"/{{{routes.id_name}}}"
    for path, method, endpoint, name, model, about in (
        ("", "GET", list_groups, f"list_{routes.plural}", routes.page, routes.page.__doc__),
        (one, "GET", get_group, f"get_{routes.noun}", routes.model, routes.model.__doc__),
        (one, "DELETE", cancel_group, f"cancel_{routes.noun}", routes.model, cancel_group.__doc__),
    ):
        router.add_api_route(
            path,
            endpoint,
            methods=[method],
            name=name,
            description=inspect.cleandoc(about or ""),
            response_model=model,
            responses={} if path == "" else _ERRORS,
        )
