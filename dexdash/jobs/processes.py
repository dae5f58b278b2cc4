"""Worker slots that are spawned processes, for the pools of this machine
(`dexdash.jobs.local_pool.LocalPool`, `dexdash.jobs.eval_pool.EvalPool`).

Each worker is a `spawn`ed process (never forked: MuJoCo's GL contexts and torch do not
survive a fork) with a pipe to the pool; the pool's supervisor thread waits on the pipes and
the processes' sentinels at once (`wait`), reads each slot's messages and sees its end
(`ended`). `stop` ends them all: they get `grace_s` to finish, then the pool's abandon
flag, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import multiprocessing.connection
import signal
import time
from collections.abc import Callable, Sequence
from typing import Any

from dexdash.jobs.supervisor import ABANDON_S, Slot

__all__ = ["ProcessSlot", "describe_exit", "ended", "stop", "wait"]

_KILL_AFTER_S = 2.0


class ProcessSlot(Slot):
    """A slot whose worker is a spawned process with a pipe to the pool (`conn`)."""

    def __init__(self, index: int) -> None:
        super().__init__(index)
        self.process: Any = None
        self.conn: Any = None

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive()

    def start(
        self,
        ctx: Any,
        target: Callable[..., None],
        args: tuple[Any, ...],
        *,
        duplex: bool,
        name: str = "dexdash-worker",
    ) -> None:
        """Start the slot's process `<name>-<slot>`: `target(conn, *args)`, `conn` its end of
        a new pipe (duplex: the pool answers on it)."""
        here, there = ctx.Pipe(duplex=duplex)  # simplex: (the receiving end, the sending end)
        self.process = ctx.Process(
            target=target, args=(there, *args), name=f"{name}-{self.index}", daemon=True
        )
        self.process.start()
        there.close()  # the child holds its own end; EOF here once it exits
        self.conn = here

    def messages(self) -> list[Any]:
        """What its worker has sent since the last look (nothing once the pipe is closed)."""
        conn = self.conn
        found: list[Any] = []
        if conn is None or conn.closed:
            return found
        try:
            while conn.poll():
                found.append(conn.recv())
        except (EOFError, OSError):
            pass
        return found


def describe_exit(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"exit code {code} ({signal.Signals(-code).name})"
        except ValueError:
            pass
    return f"exit code {code}"


def wait(
    slots: Sequence[ProcessSlot],
    timeout_s: float,
    idle: Callable[[float], object] = time.sleep,
) -> None:
    """Until a live slot's worker has sent something or ended, at most `timeout_s`
    (`idle(timeout_s)` when no slot has a live worker)."""
    waitables = []
    for slot in slots:
        if slot.process is not None and slot.restart_at is None:
            waitables.append(slot.process.sentinel)
            if slot.conn is not None and not slot.conn.closed:  # a dead one's is closed
                waitables.append(slot.conn)
    if waitables:
        multiprocessing.connection.wait(waitables, timeout=timeout_s)
    else:
        idle(timeout_s)


def ended(slot: ProcessSlot) -> tuple[str, int | None] | None:
    """Once the slot's worker has ended (its messages read first): why, and its pid."""
    code = slot.process.exitcode
    if code is None:
        return None
    slot.conn.close()
    return describe_exit(code), slot.process.pid


def stop(slots: Sequence[ProcessSlot], grace_s: float, abandon: Any) -> None:
    """End every slot's worker: `grace_s` to finish (its pool has stopped its claims), then
    `ABANDON_S` after the pool's `abandon` flag is set, then SIGTERM, then SIGKILL."""
    processes = [s.process for s in slots if s.process is not None]
    if _join_all(processes, grace_s):
        return
    abandon.value = 1
    if _join_all(processes, ABANDON_S):
        return
    for process in processes:
        if process.is_alive():
            process.terminate()
    if not _join_all(processes, _KILL_AFTER_S):
        for process in processes:
            if process.is_alive():
                process.kill()
        _join_all(processes, None)


def _join_all(processes: list[Any], timeout_s: float | None) -> bool:
    """Join every process within `timeout_s` in all (None: wait); True if all ended."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    for process in processes:
        remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
        process.join(remaining)
    return all(p.exitcode is not None for p in processes)
