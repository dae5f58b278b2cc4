"""The server's side of one Ray actor: `RemoteRunner`, an `EpisodeRunner` whose episodes run
on a `dexdash.jobs.ray_actor.EpisodeActor` on any node.

A server `Worker` (in a thread of the server, `dexdash.jobs.ray_pool`) claims episodes and
records them exactly as a local worker does; only where the episodes run differs:

- loading a job (`RemoteJobs`, the worker's `LoadRunner`): the plan goes to the actor, with
  the agent's file when it names one (`AgentShipper`: put into Ray's object store once per
  job, whichever actors load it);
- running: the actor's `run` stream is read here (`ray_wire`): viewer datagrams go on to the
  server's viewer (one non-blocking send each: dropped when it cannot keep up), batch rows
  get their next index from the worker's claims, operator prompts are answered by the
  worker's operator, and a finished episode's video bytes are written into the job's
  `videos/` before the outcome is handed to the worker to record;
- stopping: the worker's stop check runs here, between reads of the stream; when it raises
  (the job was cancelled, the pool stops) the actor is told to stop before its next control
  step, and once its stream has ended the same exception is raised to the worker (an
  episode that ended first is still handed over to be recorded);
- the actor is gone (killed, crashed, its node lost): `WorkerLost`, whose episodes the pool
  retries elsewhere.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.errors import DexdashError
from dexdash.io.durable import write_bytes_durably
from dexdash.io.video import episode_video_path
from dexdash.jobs.episode_runner import EpisodeCancelled, EpisodeInterrupted, WorkerLost
from dexdash.jobs.ray_wire import (
    Ask,
    Finished,
    Frames,
    NeedIndex,
    ShippedFile,
    file_digest,
    shipped_agent,
)
from dexdash.rollout.local_runner import EpisodeRunner, RunContext
from dexdash.rollout.operator import Operator
from dexdash.rollout.plan import RunPlan

if TYPE_CHECKING:
    from dexdash.rollout.planned import EpisodeOutcome

__all__ = ["AgentShipper", "FrameForwarder", "RemoteJobs", "RemoteRunner", "describe_end"]

_POLL_S = 0.05  # how often the stop check runs while an actor works
# How long an actor told to stop gets to end its stream before it counts as lost (one
# control step is enough; a robot's step can take its timeout).
_STOP_WAIT_S = 30.0
_SHIPPED_JOBS = 8  # jobs whose shipped file stays in the object store
# Messages of an actor's stream not yet read here: past them the actor waits (its viewer
# datagrams meanwhile drop the oldest), so a server busy recording never piles them up.
STREAM_BACKLOG = 16


def describe_end(ray: Any, exc: BaseException) -> str:
    """Why an actor's call raised, in one line (an `ActorDiedError` ends with why: "... it
    was killed by `ray.kill`.", "... its node has died. ..."; Ray's advice after that is left
    out)."""
    if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(exc.cause, BaseException):
        cause = exc.cause
        return str(cause) if isinstance(cause, DexdashError) else f"{type(cause).__name__}: {cause}"
    if isinstance(exc, ray.exceptions.ActorUnavailableError):  # no answer: counted as lost
        return f"its actor stopped answering (its node lost?): {str(exc).split('. ')[0]}"
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    reason = lines[-1] if lines else type(exc).__name__
    return reason.split(" Some common causes")[0].rstrip(".")


class AgentShipper:
    """The agent files of jobs, put into Ray's object store once per job and shared by all
    the actors that load the job (the last `_SHIPPED_JOBS` jobs' are kept)."""

    def __init__(self, ray: Any) -> None:
        self._ray = ray
        self._lock = threading.Lock()
        self._jobs: OrderedDict[str, ShippedFile | None] = OrderedDict()

    def ship(self, job_id: str, agent: str) -> ShippedFile | None:
        """The `ShippedFile` of the job's agent (None: it needs no file from this server)."""
        with self._lock:
            if job_id in self._jobs:
                self._jobs.move_to_end(job_id)
                return self._jobs[job_id]
            shipped = self._put(agent)
            self._jobs[job_id] = shipped
            while len(self._jobs) > _SHIPPED_JOBS:
                self._jobs.popitem(last=False)  # its object goes once no actor holds it
            return shipped

    def _put(self, agent: str) -> ShippedFile | None:
        found = shipped_agent(agent)
        if found is None:
            return None
        prefix, path = found
        if not path.is_file():
            raise DexdashError(
                f"agent {agent!r}: no such file {path} on the server, which sends it to "
                "the actors' nodes"
            )
        data = path.read_bytes()
        return ShippedFile(
            digest=file_digest(path), name=path.name, prefix=prefix, data=self._ray.put(data)
        )


class FrameForwarder:
    """Sends the viewer datagrams of actors on to the server's viewer at `address`, never
    waiting: a datagram the socket cannot take now is dropped, as the feed itself does."""

    def __init__(self, address: tuple[str, int]) -> None:
        host, port = address
        family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self._address = sockaddr
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.sent = 0
        self.dropped = 0

    def forward(self, datagrams: Iterable[bytes]) -> None:
        for datagram in datagrams:
            try:
                self._sock.sendto(datagram, self._address)
            except OSError:  # EAGAIN, ENOBUFS: dropped, by design
                self.dropped += 1
            else:
                self.sent += 1

    def close(self) -> None:
        self._sock.close()


class RemoteJobs:
    """The `LoadRunner` of a server worker whose episodes run on Ray actor `actor`."""

    def __init__(
        self,
        ray: Any,
        actor: Any,
        *,
        shipper: AgentShipper,
        frames: FrameForwarder | None,
        pid: Callable[[], int | None],
    ) -> None:
        self._ray = ray
        self._actor = actor
        self._shipper = shipper
        self._frames = frames
        self._pid = pid
        self._run_ids = iter(range(1 << 62))

    def __call__(self, plan: RunPlan, context: RunContext) -> EpisodeRunner:
        shipped = self._shipper.ship(context.run_name, plan.agent)
        env_args = self.wait(
            self._actor.load.remote(context.run_name, plan, shipped), _check_of(context)
        )
        return RemoteRunner(self, plan, context, env_args)

    def next_run_id(self) -> int:
        return next(self._run_ids)

    def wait(self, ref: Any, check_stop: Callable[[], None]) -> Any:
        """The result of the actor's call `ref`, running `check_stop` while it works (what it
        raises is raised; the call goes on); `WorkerLost` when the actor is gone."""
        while not self._ray.wait([ref], timeout=_POLL_S)[0]:
            check_stop()
        return self.get(ref)

    def get(self, ref: Any) -> Any:
        """`ray.get(ref)`, with what the actor raised raised here (its remote traceback as
        the cause), and `WorkerLost` when the actor is gone."""
        ray = self._ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            if isinstance(exc.cause, Exception):
                raise exc.cause from exc
            raise WorkerLost(describe_end(ray, exc), pid=self._pid()) from exc
        except ray.exceptions.RayError as exc:  # ActorDiedError, ActorUnavailableError, ...
            raise WorkerLost(describe_end(ray, exc), pid=self._pid()) from exc


def _check_of(context: RunContext) -> Callable[[], None]:
    """The context's stop check, or one that never stops."""
    return context.check_stop or (lambda: None)


class RemoteRunner:
    """A job loaded on an actor (see the module docstring)."""

    def __init__(
        self, jobs: RemoteJobs, plan: RunPlan, context: RunContext, env_args: dict[str, Any]
    ) -> None:
        self._jobs = jobs
        self.plan = plan
        self.context = context
        self._env_args = env_args

    @property
    def env_args(self) -> dict[str, Any]:
        return self._env_args

    def run(
        self, indices: Iterable[int], *, operator: Operator | None = None
    ) -> Iterator[EpisodeOutcome]:
        return self._drive(iter(indices), operator)

    def close(self) -> None:
        with contextlib.suppress(Exception):  # a lost actor has nothing left to close
            self._jobs._actor.drop.remote(self.context.run_name)

    def _drive(self, indices: Iterator[int], operator: Operator | None) -> Iterator[EpisodeOutcome]:
        jobs, ray, actor = self._jobs, self._jobs._ray, self._jobs._actor
        run_id = jobs.next_run_id()
        stream = actor.run.options(_generator_backpressure_num_objects=STREAM_BACKLOG).remote(
            run_id, self.context.run_name, None
        )
        stopping: BaseException | None = None  # why the actor was told to stop, once it was
        stop_by = 0.0

        def stop(exc: BaseException) -> None:
            nonlocal stopping, stop_by
            stopping, stop_by = exc, time.monotonic() + _STOP_WAIT_S
            kind = "cancelled" if isinstance(exc, EpisodeCancelled) else "interrupted"
            actor.interrupt.remote(run_id, kind, str(exc))

        check_stop = _check_of(self.context)
        try:
            while True:
                if stopping is None:
                    try:
                        check_stop()
                    except (EpisodeCancelled, EpisodeInterrupted) as exc:
                        stop(exc)
                elif time.monotonic() > stop_by:
                    raise WorkerLost(
                        f"it did not stop within {_STOP_WAIT_S:.0f} s of being told to",
                        pid=jobs._pid(),
                    ) from stopping
                if not ray.wait([stream], timeout=_POLL_S)[0]:
                    continue
                try:
                    message = jobs.get(next(stream))
                except StopIteration:
                    break
                except Exception:
                    if stopping is not None:  # what it raised on being told to stop
                        raise stopping from None
                    raise
                if isinstance(message, Frames):
                    if jobs._frames is not None:
                        jobs._frames.forward(message.datagrams)
                elif isinstance(message, NeedIndex):
                    given = None if stopping is not None else next(indices, None)
                    actor.reply.remote(run_id, given)
                elif isinstance(message, Ask):
                    if stopping is None:
                        try:
                            actor.reply.remote(run_id, self._answer(message, operator))
                        except Exception as exc:  # the prompt was withdrawn, the job cancelled
                            stop(exc)
                elif isinstance(message, Finished):  # recorded even once told to stop: it
                    yield self._outcome(message)  # ended first (or awaited its label)
                else:
                    stop(DexdashError(f"an actor sent {type(message).__name__}, not a message"))
        except GeneratorExit:  # the worker stopped reading (it could not record): stop too
            if stopping is None:
                actor.interrupt.remote(run_id, "interrupted", "the server stopped reading")
            raise
        if stopping is not None:
            raise stopping

    def _answer(self, ask: Ask, operator: Operator | None) -> Any:
        if operator is None:
            raise DexdashError(f"the actor asked the operator {ask.method}: this job has none")
        if ask.method not in ("confirm_ready", "should_stop", "label_success"):
            raise DexdashError(f"the actor asked the operator {ask.method!r}: not a prompt")
        return getattr(operator, ask.method)(*ask.args)

    def _outcome(self, finished: Finished) -> EpisodeOutcome:
        """The outcome as the worker records it: its video written into the job's files."""
        outcome = finished.outcome
        if finished.video is None:
            return outcome
        video_dir = self.context.video_dir()
        assert video_dir is not None  # a server job's videos go to its files
        path: Path = episode_video_path(video_dir, outcome.result.stats.index)
        write_bytes_durably(path, finished.video)
        return dataclasses.replace(outcome, episode_video=os.fspath(path))
