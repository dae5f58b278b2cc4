"""The routes every group of jobs has (a sweep, a robustness run, a duel), added to its
router by `add_group_routes`: the groups, newest first (`GET ""`), one group now
(`GET /{id}`), and cancelling its unfinished jobs, keeping what finished (`DELETE /{id}`).

A group's router says where its groups are in the store, how one reads over HTTP and what
each route's page says (`GroupRoutes`); creating a group is its own route.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Generic, Protocol, TypeVar

from fastapi import APIRouter, Path, Query
from pydantic import BaseModel

from dexdash.api.deps import StoreDep, TrustedDep
from dexdash.api.schemas import ErrorPublic
from dexdash.jobs.store import Store

__all__ = ["GroupRoutes", "add_group_routes", "cancel_unfinished"]

_ERRORS: dict[int | str, dict[str, object]] = {404: {"model": ErrorPublic}}


class Group(Protocol):
    @property
    def job_ids(self) -> Sequence[str]: ...


G = TypeVar("G", bound=Group)


class GroupTable(Protocol[G]):
    """A table of groups in the store (`store.sweeps`, `store.robustness`, `store.duels`)."""

    def get(self, group_id: str) -> G: ...

    def list(self, *, limit: int = ..., offset: int = ...) -> list[G]: ...

    def count(self) -> int: ...


@dataclass(frozen=True)
class GroupRoutes(Generic[G]):
    """What a group's routes need: its name (`noun`, `plural`: the routes are `list_<plural>`,
    `get_<noun>` and `cancel_<noun>`), its id's path parameter, its table in the store,
    `public(store, group, trusted=...)` (a group as the API returns it: `model`; `page` the
    list's), and each route's description."""

    noun: str
    plural: str
    id_name: str
    table: Callable[[Store], GroupTable[G]]
    public: Callable[..., BaseModel]
    model: type[BaseModel]
    page: type[BaseModel]
    list_doc: str
    get_doc: str
    cancel_doc: str


def cancel_unfinished(store: Store, job_ids: Sequence[str]) -> None:
    """Cancel a group's jobs that have not finished (what finished is kept)."""
    for job_id in job_ids:
        if not store.get_job(job_id).finished:
            store.cancel_job(job_id)


def add_group_routes(router: APIRouter, routes: GroupRoutes[G]) -> None:
    """Add the list, get and cancel routes of `routes`' groups to `router`."""
    # Real annotations (no `from __future__ import annotations` here): FastAPI reads them
    # from the functions, and the id's is made here, with the group's own parameter name.
    GroupId = Annotated[str, Path(alias=routes.id_name)]

    def list_groups(
        store: StoreDep,
        trusted: TrustedDep,
        limit: Annotated[int, Query(ge=1, le=200)] = 20,
        offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
    ) -> BaseModel:
        table = routes.table(store)
        groups = table.list(limit=limit, offset=offset)
        data = [routes.public(store, g, trusted=trusted) for g in groups]
        return routes.page(data=data, count=table.count())

    def get_group(group_id: GroupId, store: StoreDep, trusted: TrustedDep) -> BaseModel:
        return routes.public(store, routes.table(store).get(group_id), trusted=trusted)

    def cancel_group(group_id: GroupId, store: StoreDep) -> BaseModel:
        group = routes.table(store).get(group_id)
        cancel_unfinished(store, group.job_ids)
        return routes.public(store, group, trusted=True)

    path = f"/{{{routes.id_name}}}"
    router.add_api_route(
        "",
        list_groups,
        methods=["GET"],
        name=f"list_{routes.plural}",
        description=routes.list_doc,
        response_model=routes.page,
    )
    router.add_api_route(
        path,
        get_group,
        methods=["GET"],
        name=f"get_{routes.noun}",
        description=routes.get_doc,
        response_model=routes.model,
        responses=_ERRORS,
    )
    router.add_api_route(
        path,
        cancel_group,
        methods=["DELETE"],
        name=f"cancel_{routes.noun}",
        description=routes.cancel_doc,
        response_model=routes.model,
        responses=_ERRORS,
    )
