"""`EpisodeActor`: the body of a Ray actor that runs a server's episodes, on any node.

It never opens the job store and never writes the server's runs directory: it gets a job's
`RunPlan` (`load`), runs the episodes it is given (`run`, a Ray streaming generator) on a
`dexdash.rollout.local_runner.LocalRunner`, and streams back what happened
(`dexdash.jobs.ray_wire`). The server's `dexdash.jobs.ray_runner.RemoteRunner` reads that
stream and records every outcome as a local worker would.

What the actor keeps on its node: the last `MAX_CACHED_JOBS` jobs' envs and policies, the
files it was shipped (a per-node cache: `ray_wire.fetch_shipped`), and an episode's video
file only until its bytes are sent. Its viewer feed publishes to a loopback socket of its
own; a thread moves those datagrams into a bounded buffer that `run` drains into its stream
(the oldest dropped when the buffer is full: the viewer shows the latest).

The server stops an episode with `interrupt`: the actor's check before every control step
raises `EpisodeCancelled` or `EpisodeInterrupted`, so the episode ends within one step.
`reply` answers the stream's `NeedIndex` and `Ask` messages. The actor runs several calls at
once (Ray's `max_concurrency`), so those reach it while `run` streams.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import os
import queue
import shutil
import socket
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.jobs.episode_runner import EpisodeCancelled, EpisodeInterrupted
from dexdash.jobs.ray_wire import (
    Ask,
    Finished,
    Frames,
    Message,
    NeedIndex,
    ShippedCopy,
    ShippedFile,
)
from dexdash.rollout.batch import sim_threads_for
from dexdash.rollout.local_runner import LocalRunner, RunContext
from dexdash.rollout.plan import RunPlan

if TYPE_CHECKING:
    from dexdash.rollout.planned import EpisodeOutcome

__all__ = ["ACTOR_CONCURRENCY", "MAX_CACHED_JOBS", "EpisodeActor"]

MAX_CACHED_JOBS = 2
# `run` streams while `interrupt`, `reply`, `drop` and `ready` calls come in.
ACTOR_CONCURRENCY = 4
_FLUSH_S = 1 / 30  # how often `run` looks for viewer datagrams to send on (the feed's cap)
_FRAME_BUFFER = 64  # viewer datagrams kept while the server reads slower than they come
_REPLY_POLL_S = 0.1
_INTERRUPTS = {"cancelled": EpisodeCancelled, "interrupted": EpisodeInterrupted}


def _video_dir() -> Path:
    """This actor's scratch directory for videos on its node, `<tmp>/dexdash-videos-<uid>/
    <pid>`; those of actors no longer running (killed with a video half written) are
    removed."""
    root = Path(tempfile.gettempdir()) / f"dexdash-videos-{os.getuid()}"
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    for other in root.iterdir():
        if other.name.isdigit() and not _running(int(other.name)):
            shutil.rmtree(other, ignore_errors=True)
    mine = root / str(os.getpid())
    shutil.rmtree(mine, ignore_errors=True)  # an earlier process's with this pid
    mine.mkdir(mode=0o700)
    return mine


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's: running
        return True
    return True


class _FrameRelay:
    """A loopback datagram socket that the actor's viewer feed publishes to, and the
    bounded buffer its thread fills (the oldest datagram dropped when it is full)."""

    def __init__(self) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self.address: tuple[str, int] = self._sock.getsockname()
        self._buffer: collections.deque[bytes] = collections.deque(maxlen=_FRAME_BUFFER)
        self._lock = threading.Lock()
        threading.Thread(target=self._receive, name="dexdash-frame-relay", daemon=True).start()

    def _receive(self) -> None:
        from dexdash.viz.channel import MAX_DATAGRAM_BYTES

        while True:
            try:
                datagram = self._sock.recv(MAX_DATAGRAM_BYTES)
            except OSError:  # closed: the actor ends
                return
            with self._lock:
                self._buffer.append(datagram)

    def take(self) -> tuple[bytes, ...]:
        with self._lock:
            datagrams = tuple(self._buffer)
            self._buffer.clear()
        return datagrams


class _RelayedOperator:
    """The operator of a real-robot episode on this actor: each prompt goes up the stream
    (`Ask`) and waits for the server's answer."""

    def __init__(self, actor: EpisodeActor, out: queue.SimpleQueue[Any]) -> None:
        self._actor = actor
        self._out = out

    def _ask(self, method: str, *args: Any) -> Any:
        self._out.put(Ask(method, args))
        return self._actor._await_reply()

    def confirm_ready(self, index: int) -> bool:
        return bool(self._ask("confirm_ready", index))

    def should_stop(self) -> bool:
        return bool(self._ask("should_stop"))

    def label_success(self, index: int) -> bool | None:
        label = self._ask("label_success", index)
        return None if label is None else bool(label)

    def confirm_env_mismatch(self, expected: str, got: str) -> bool:
        return bool(self._ask("confirm_env_mismatch", expected, got))


_END = object()


@dataclasses.dataclass(frozen=True)
class _Raised:
    exc: BaseException


class EpisodeActor:
    """One actor (`ray.remote(EpisodeActor)`): worker `name`'s episodes, with its viewer
    frames relayed to the server when `viewer` is true. A batch steps its rows' envs on as
    many threads as the `cpus` the actor was placed with (`--ray_resources`)."""

    def __init__(self, name: str, viewer: bool = False, cpus: float = 1) -> None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        self._name = name
        self._sim_threads = sim_threads_for(1, cores=cpus)
        self._loaded: OrderedDict[str, LocalRunner] = OrderedDict()
        self._copies: dict[str, ShippedCopy] = {}  # the shipped files loaded jobs hold
        # Calls of a threaded actor may arrive out of order: an interrupt or a reply names
        # the run it is for, and the thread of a run heeds only its own.
        self._interrupts: dict[int, tuple[str, str]] = {}
        self._current = threading.local()  # .run_id: the run of this episode thread
        self._replies: queue.SimpleQueue[tuple[int, Any]] = queue.SimpleQueue()
        # Held by the thread that runs a run's episodes: a run the server stopped reading
        # finishes its control step before the next run touches the same env.
        self._episodes = threading.Lock()
        self._videos = _video_dir()
        self._relay: _FrameRelay | None = None
        self._feed: Any = None
        if viewer:
            from dexdash.viz.feed import EpisodeFeed

            self._relay = _FrameRelay()
            self._feed = EpisodeFeed(self._relay.address, worker=name)

    def ready(self) -> tuple[int, str]:
        """This actor's pid and its node's Ray id, once it is placed and constructed."""
        import ray

        return os.getpid(), ray.get_runtime_context().get_node_id()

    # -- calls of the server while `run` streams

    def interrupt(self, run_id: int, kind: str, message: str) -> None:
        """Stop run `run_id`'s episode(s) before the next control step: `kind` "cancelled"
        raises `EpisodeCancelled(message)`, "interrupted" `EpisodeInterrupted(message)`."""
        if kind not in _INTERRUPTS:
            raise ValueError(f"kind is one of {', '.join(_INTERRUPTS)}; got {kind!r}")
        self._interrupts[run_id] = (kind, message)

    def reply(self, run_id: int, value: Any) -> None:
        """The server's answer to run `run_id`'s last `NeedIndex` or `Ask`."""
        self._replies.put((run_id, value))

    def drop(self, job_id: str) -> None:
        """Close the job's env(s) and policy (the server is done with it)."""
        runner = self._loaded.pop(job_id, None)
        if runner is not None:
            runner.close()
        copy = self._copies.pop(job_id, None)
        if copy is not None:  # the node's cache may prune it now
            copy.release()
        shutil.rmtree(self._videos / job_id, ignore_errors=True)

    # -- a job and its episodes

    def load(self, job_id: str, plan: RunPlan, shipped: ShippedFile | None) -> dict[str, Any]:
        """Load the job's env(s) and policy (its agent's file from `shipped`, fetched once
        per node); the env's `serialize()`."""
        runner = self._loaded.get(job_id)
        if runner is None:
            if shipped is not None:
                import ray

                from dexdash.jobs.ray_wire import fetch_shipped

                copy = fetch_shipped(shipped, ray.get)
                self._copies[job_id] = copy
                plan = dataclasses.replace(plan, agent=shipped.agent(copy.path))
            video_dir = self._videos / job_id

            def videos() -> Path:
                video_dir.mkdir(parents=True, exist_ok=True)
                return video_dir

            context = RunContext(
                job_id, video_dir=videos, check_stop=self._check, feed=self._feed,
                sim_threads=self._sim_threads,
            )  # fmt: skip
            try:
                runner = LocalRunner(plan, context)
            except BaseException:
                self.drop(job_id)  # lets go of its shipped file
                raise
            self._loaded[job_id] = runner
            while len(self._loaded) > MAX_CACHED_JOBS:
                self.drop(next(iter(self._loaded)))
        self._loaded.move_to_end(job_id)
        return runner.env_args

    def run(self, run_id: int, job_id: str, index: int | None) -> Iterator[Message]:
        """Episode `index` of the loaded job, or with None a batch whose indices the server
        gives one by one (`NeedIndex`); streams what happens (`ray_wire`) and raises what
        ended the episode(s) otherwise. `run_id` (increasing) names the run in the server's
        `interrupt` and `reply` calls."""
        runner = self._loaded.get(job_id)
        if runner is None:
            raise KeyError(f"job {job_id} is not loaded on actor {self._name}; load it first")
        out: queue.SimpleQueue[Any] = queue.SimpleQueue()
        operator = _RelayedOperator(self, out) if runner.plan.real else None

        def indices() -> Iterator[int]:
            while True:
                out.put(NeedIndex())
                next_index = self._await_reply()
                if next_index is None:
                    return
                yield int(next_index)

        def work() -> None:
            self._current.run_id = run_id
            try:
                self._episodes.acquire()
                # The runs before this one have ended (they held the lock): their interrupts
                # are done with.
                for old in [r for r in self._interrupts if r < run_id]:
                    del self._interrupts[old]
                given = indices() if index is None else iter([index])
                for outcome in runner.run(given, operator=operator):
                    out.put(self._finished(outcome))
            except BaseException as exc:
                out.put(_Raised(exc))
            else:
                out.put(_END)
            finally:
                self._episodes.release()

        thread = threading.Thread(target=work, name=f"dexdash-episodes-{self._name}", daemon=True)
        thread.start()
        try:
            while True:
                try:
                    item = out.get(timeout=_FLUSH_S)
                except queue.Empty:
                    item = None
                if self._relay is not None and (datagrams := self._relay.take()):
                    yield Frames(datagrams)
                if item is None:
                    continue
                if item is _END:
                    break
                if isinstance(item, _Raised):
                    raise item.exc
                yield item
        finally:
            if thread.is_alive():  # the stream was dropped: the episode must not go on
                self._interrupts[run_id] = ("interrupted", f"worker {self._name}: the server left")
                thread.join()
        if self._relay is not None and (datagrams := self._relay.take()):
            yield Frames(datagrams)

    # -- inside the episode thread

    def _check(self) -> None:
        """Before every control step: stop if the server said so."""
        interrupt = self._interrupts.get(getattr(self._current, "run_id", -1))
        if interrupt is not None:
            kind, message = interrupt
            raise _INTERRUPTS[kind](message)

    def _await_reply(self) -> Any:
        while True:
            self._check()
            with contextlib.suppress(queue.Empty):
                run_id, value = self._replies.get(timeout=_REPLY_POLL_S)
                if run_id == self._current.run_id:
                    return value

    def _finished(self, outcome: EpisodeOutcome) -> Finished:
        video = None
        if outcome.episode_video is not None:
            path = Path(outcome.episode_video)
            video = path.read_bytes()
            path.unlink()
        return Finished(dataclasses.replace(outcome, episode_video=None), video)
