"""How a server worker's episodes end, and where they run (`LoadRunner`).

A `dexdash.jobs.worker.Worker` claims episodes and records their outcomes; the episodes
themselves run on the runner it loaded for their job (`LoadRunner(plan, context)`, an
`dexdash.rollout.local_runner.EpisodeRunner`):

- `dexdash.rollout.local_runner.LocalRunner`: the job's env(s) and policy in this process
  (the local pool's workers, and `dexdash eval`'s processes);
- `dexdash.jobs.ray_runner.RemoteRunner`: a Ray actor on any node of a cluster, which gets
  the plan and the episode indices and sends back the outcomes (`--backend ray`).

Either way the worker records the outcome through the same code (`Worker._record`: the
HDF5 file, the video, the store row), and the same exceptions tell it how an episode ended:
`EpisodeCancelled` (the job was cancelled), `EpisodeInterrupted` (the worker stops: the
episode is re-queued), `WorkerLost` (the process that ran it is gone: the pool retries it).
"""

from __future__ import annotations

from collections.abc import Callable

from dexdash.errors import DexdashError
from dexdash.rollout.local_runner import EpisodeRunner, LocalRunner, RunContext
from dexdash.rollout.plan import RunPlan

__all__ = [
    "EpisodeCancelled",
    "EpisodeInterrupted",
    "LoadRunner",
    "WorkerLost",
    "load_local",
]


class EpisodeCancelled(DexdashError):
    """The episode's job was cancelled (or failed) while the episode ran."""


class EpisodeInterrupted(DexdashError):
    """The worker is stopping (pool shutdown, parent gone): the episode is re-queued."""


class WorkerLost(BaseException):
    """The process that ran the episode is gone (a Ray actor whose node died, that was
    killed or crashed): the pool retries its episodes, as it does a dead local worker's.

    A `BaseException`, as `SystemExit` is: no `except Exception` of the worker may record
    the episode as failed for good; it is still claimed, and the pool's supervisor gives it
    another attempt (or fails it after the last one)."""

    def __init__(self, cause: str, *, pid: int | None = None) -> None:
        super().__init__(cause)
        self.cause = cause
        self.pid = pid


# How a worker gets the runner of a job's episodes: in its process, or on a Ray actor.
LoadRunner = Callable[[RunPlan, RunContext], EpisodeRunner]


def load_local(plan: RunPlan, context: RunContext) -> EpisodeRunner:
    """`LoadRunner` of a worker whose episodes run in its own process. A URL or `hf://`
    agent runs from the copy the server fetched, with its access checks, when the job was
    submitted; a worker never fetches one itself, so a copy that is gone is refused."""
    check_fetched(plan.agent)
    return LocalRunner(plan, context)


def check_fetched(agent: str) -> None:
    """Raise `DexdashError` if `agent` is a URL or `hf://` agent whose fetched copy is not
    in the server's download cache."""
    from dexdash.jobs.ray_wire import shipped_agent
    from dexdash.policy.agents.ref import AgentRef

    if AgentRef.parse(agent).kind not in ("url", "hf"):
        return
    found = shipped_agent(agent)
    assert found is not None
    _, path = found
    if not path.is_file():
        raise DexdashError(
            f"agent {agent!r}: the copy the server fetched when the job was submitted is "
            f"gone from its download cache ({path}); workers never fetch an agent "
            "themselves (the server's access checks would not hold): submit the job again"
        )
