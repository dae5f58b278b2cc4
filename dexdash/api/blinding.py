"""What a duel at a robot hides while it runs: its two jobs, from every reader.

Until such a duel ends (`dexdash.jobs.duels.Duels.blind`) its operator must not learn which
agent runs, so nothing names its jobs: every route with a job id (`/api/jobs/{id}/...`,
`?job=` of the comparison) refuses them with 403 (`HiddenByDuel`, naming the duel to read
instead), the job list, the leaderboard and the event stream leave them out, and the viewer
calls their episodes by the duel's pair and policy (`EpisodeAlias`). The duel's own routes
(`/api/duels/{id}`, its prompt and operator) say what the operator needs in those terms.
"""

from __future__ import annotations

import time
from collections.abc import Collection

from fastapi import Request

from dexdash.errors import DexdashError
from dexdash.jobs.duels import DuelRow
from dexdash.jobs.store import Store

__all__ = ["EpisodeAlias", "HiddenByDuel", "check_not_blind", "hide_blind_jobs"]


class HiddenByDuel(DexdashError, PermissionError):
    """A job of a duel at a robot that has not ended: shown only as the duel's policies."""

    def __init__(self, job_id: str, duel: DuelRow) -> None:
        super().__init__(
            f"job {job_id} is one side of duel {duel.id}, which runs blind at the robot; "
            f"until it ends it is shown only as /api/duels/{duel.id} shows it"
        )


def check_not_blind(store: Store, job_ids: Collection[str]) -> None:
    """Raise `HiddenByDuel` for the first of `job_ids` a running blind duel hides."""
    if not job_ids:
        return
    blind = store.duels.blind()
    for job_id in job_ids:
        if job_id in blind:
            raise HiddenByDuel(job_id, blind[job_id])


def hide_blind_jobs(request: Request) -> None:
    """The API's dependency: a route naming a job of a blind duel (the path's `job_id`, the
    query's `job`) refuses it."""
    named = [request.path_params.get("job_id"), *request.query_params.getlist("job")]
    check_not_blind(request.state.core.store, [j for j in named if isinstance(j, str)])


class EpisodeAlias:
    """How the viewer names episode (job id, index): `duel D · pair k · policy p` for a
    blind duel's, None (its own name) for the others. The store is read at most once every
    `refresh_s` (the viewer asks on every frame it draws)."""

    def __init__(self, store: Store, *, refresh_s: float = 1.0) -> None:
        self._store = store
        self._refresh_s = float(refresh_s)
        self._read_at = -float("inf")
        self._blind: dict[str, DuelRow] = {}

    def __call__(self, job_id: str, index: int) -> str | None:
        now = time.monotonic()
        if now - self._read_at >= self._refresh_s:
            self._blind, self._read_at = self._store.duels.blind(), now
        duel = self._blind.get(job_id)
        if duel is None:
            return None
        return f"duel {duel.id} · pair {index} · policy {duel.policy_of(job_id, index)}"
