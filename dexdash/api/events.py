"""Server-sent events: job and episode changes, pushed to every `GET /api/events` client.

One `EventHub` per app watches the store: every `poll_s` it asks SQLite whether anything
was committed since it last looked (`PRAGMA data_version`, a few microseconds, no disk
read). Only then does it read the light state of the jobs it follows (new ones and
unfinished ones, plus finished ones whose episodes still run) and of their episodes, and
publish what changed:

- `job`: `{"id", "status", "error", "progress": {...counts}}` when a job appears or its
  status or counts change;
- `episode`: `{"job_id", "index", "status", "attempts", "worker", "success", "verdict",
  "label_source"}` when an episode leaves its initial `queued` state or changes again (a
  label correction included);
- `prompt`: `{"id", "job_id", "episode_index", "kind", "status", "answer", "answered_by"}`
  (status `pending`, `answered` or `withdrawn`) when the operator is asked something and
  when it is answered or withdrawn.

Workers in other processes write the store, so the store (not in-process calls) is the
source of every event. Each client has a bounded queue; a client that falls that far
behind is disconnected (it reconnects and re-reads the state). The stream sends a comment
as a heartbeat every `heartbeat_s`, so proxies keep it open and a gone client is noticed.

The watcher reads the store's tables directly, read-only (the store has no change feed
yet; when it grows one, `_StoreWatcher` is what it replaces). It stops following a job once
the job and its episodes have ended, so the one later change, a label corrected over the
API, is published by that route (`publish_threadsafe`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sqlite3
import sys
import threading
import traceback
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.jobs.store import EPISODE_STATUSES, JOB_ACTIVE, JOB_FINAL, SCHEMA_VERSION, StoreError

__all__ = ["Event", "EventHub", "sse_stream"]

QUEUE_SIZE = 10_000
_INITIAL_EPISODE = ("queued", 0, None, None, None, None, "[]")


@dataclass(frozen=True)
class Event:
    """One server-sent event: its type (`job`, `episode`) and JSON data."""

    kind: str
    data: dict[str, Any]

    def encode(self, event_id: int) -> str:
        payload = json.dumps(self.data, separators=(",", ":"))
        return f"id: {event_id}\nevent: {self.kind}\ndata: {payload}\n\n"


class _StoreWatcher:
    """Diffs the store's job and episode states between polls (one thread at a time)."""

    def __init__(self, store_path: Path) -> None:
        uri = f"{Path(store_path).resolve().as_uri()}?mode=ro"
        self._conn = sqlite3.connect(
            uri, uri=True, isolation_level=None, check_same_thread=False, timeout=10.0
        )
        version = self._conn.execute("PRAGMA user_version").fetchone()[0]
        if version != SCHEMA_VERSION:
            self._conn.close()
            raise StoreError(
                f"{store_path}: store schema version {version}; the event watcher reads "
                f"version {SCHEMA_VERSION}"
            )
        self._data_version: int | None = None
        self._max_seq = 0
        self._jobs: dict[str, tuple[Any, ...]] = {}  # followed jobs: id -> (status, error, counts)
        self._episodes: dict[tuple[str, int], tuple[Any, ...]] = {}
        self._max_prompt = 0
        self._pending_prompts: set[int] = set()
        self.poll()  # the present state is the baseline: no events for it

    def close(self) -> None:
        self._conn.close()

    def poll(self) -> list[Event]:
        """The events since the last poll (none if nothing was committed)."""
        version = self._conn.execute("PRAGMA data_version").fetchone()[0]
        if version == self._data_version:
            return []
        baseline = self._data_version is None
        self._data_version = version
        followed = list(self._jobs)
        active = ", ".join(f"'{s}'" for s in JOB_ACTIVE)
        marks = ", ".join("?" for _ in followed)
        self._conn.execute("BEGIN")
        try:
            job_rows = self._conn.execute(
                f"SELECT id, seq, status, error FROM jobs WHERE seq > ? OR status IN ({active})"
                + (f" OR id IN ({marks})" if followed else ""),
                (self._max_seq, *followed),
            ).fetchall()
            ids = [r[0] for r in job_rows]
            episode_rows = []
            for start in range(0, len(ids), 500):
                chunk = ids[start : start + 500]
                episode_rows += self._conn.execute(
                    "SELECT job_id, episode_index, status, attempts, worker, success, label, "
                    "label_source, label_history "
                    f"FROM episodes WHERE job_id IN ({', '.join('?' for _ in chunk)})",
                    chunk,
                ).fetchall()
            pending = list(self._pending_prompts)
            prompt_rows = self._conn.execute(
                "SELECT id, job_id, episode_index, kind, answer, answered_at, answered_by, "
                "withdrawn_at FROM prompts WHERE id > ?"
                + (f" OR id IN ({', '.join('?' for _ in pending)})" if pending else ""),
                (self._max_prompt, *pending),
            ).fetchall()
        finally:
            self._conn.execute("ROLLBACK")
        events = self._diff(job_rows, episode_rows, emit=not baseline)
        return events + self._diff_prompts(prompt_rows, emit=not baseline)

    def _diff_prompts(self, rows: list, *, emit: bool) -> list[Event]:
        events = []
        for prompt_id, job_id, index, kind, answer, answered_at, by, withdrawn_at in rows:
            self._max_prompt = max(self._max_prompt, prompt_id)
            status = "answered" if answered_at is not None else "pending"
            if withdrawn_at is not None:
                status = "withdrawn"
            was_pending = prompt_id in self._pending_prompts
            if status == "pending":
                self._pending_prompts.add(prompt_id)
                if was_pending:
                    continue
            else:
                self._pending_prompts.discard(prompt_id)
            if emit:
                data = {
                    "id": prompt_id,
                    "job_id": job_id,
                    "episode_index": index,
                    "kind": kind,
                    "status": status,
                    "answer": None if answer is None else json.loads(answer),
                    "answered_by": by,
                }
                events.append(Event("prompt", data))
        return events

    def _diff(self, job_rows: list, episode_rows: list, *, emit: bool) -> list[Event]:
        events: list[Event] = []
        by_job: dict[str, list] = {}
        for row in episode_rows:
            by_job.setdefault(row[0], []).append(row)
        for job_id, seq, status, error in job_rows:
            self._max_seq = max(self._max_seq, seq)
            counts = dict.fromkeys(EPISODE_STATUSES, 0)
            successes = 0
            for row in by_job.get(job_id, []):
                _, index, ep_status, attempts, worker, success, label, source, history = row
                counts[ep_status] += 1
                verdict = None
                if ep_status == "completed":
                    verdict = label if label is not None else success
                successes += verdict == 1
                state = (ep_status, attempts, worker, success, label, source, history)
                key = (job_id, index)
                if state != self._episodes.get(key, _INITIAL_EPISODE):
                    self._episodes[key] = state
                    if emit:
                        events.append(
                            Event(
                                "episode",
                                {
                                    "job_id": job_id,
                                    "index": index,
                                    "status": ep_status,
                                    "attempts": attempts,
                                    "worker": worker,
                                    "success": None if success is None else bool(success),
                                    "verdict": None if verdict is None else bool(verdict),
                                    "label_source": source,
                                },
                            )
                        )
            progress = {
                "n_episodes": sum(counts.values()),
                **counts,
                "successes": successes,
                "finished": counts["completed"] + counts["failed"] + counts["cancelled"],
            }
            state = (status, error, tuple(progress.values()))
            if emit and state != self._jobs.get(job_id):
                job = {"id": job_id, "status": status, "error": error, "progress": progress}
                events.append(Event("job", job))
            if status in JOB_FINAL and counts["running"] == 0:
                self._jobs.pop(job_id, None)  # nothing about it changes by itself any more
                for index in range(progress["n_episodes"]):
                    self._episodes.pop((job_id, index), None)
            else:
                self._jobs[job_id] = state
        return events


class EventHub:
    """Watches the store at `store_path` (in a thread of its own) and fans its changes out
    to the subscribers' queues on the event loop that started it."""

    def __init__(self, store_path: str | Path, *, poll_s: float = 0.1) -> None:
        self.store_path = Path(store_path)
        self.poll_s = float(poll_s)
        self._subscribers: set[asyncio.Queue[str | None]] = set()
        self._next_id = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    async def start(self) -> None:
        """Read the store's present state (no events for it) and start watching."""
        self._loop = asyncio.get_running_loop()
        watcher = await asyncio.to_thread(_StoreWatcher, self.store_path)
        self._thread = threading.Thread(
            target=self._watch, args=(watcher,), name="dexdash-events", daemon=True
        )
        self._thread.start()

    async def stop(self) -> None:
        """Stop watching and end every subscriber's stream."""
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join)
            self._thread = None
        for queue in list(self._subscribers):
            self._end(queue)
        self._subscribers.clear()

    def subscribe(self) -> asyncio.Queue[str | None]:
        """A queue of encoded events (None: the stream ends). Event-loop thread only."""
        queue: asyncio.Queue[str | None] = asyncio.Queue(QUEUE_SIZE)
        self._subscribers.add(queue)
        return queue

    def unsubscribe(self, queue: asyncio.Queue[str | None]) -> None:
        self._subscribers.discard(queue)

    @property
    def n_subscribers(self) -> int:
        return len(self._subscribers)

    def publish_threadsafe(self, events: list[Event]) -> None:
        """`publish` from any thread (a sync route): for changes the store watcher does not
        follow, such as a label corrected on a finished job."""
        if self._loop is not None and events:
            with contextlib.suppress(RuntimeError):  # the loop has closed
                self._loop.call_soon_threadsafe(self.publish, events)

    def publish(self, events: list[Event]) -> None:
        """Queue `events` for every subscriber. Event-loop thread only."""
        for event in events:
            self._next_id += 1
            text = event.encode(self._next_id)
            for queue in list(self._subscribers):
                try:
                    queue.put_nowait(text)
                except asyncio.QueueFull:  # too far behind: drop it, it reconnects
                    self._subscribers.discard(queue)
                    self._end(queue)

    @staticmethod
    def _end(queue: asyncio.Queue[str | None]) -> None:
        while True:
            try:
                queue.put_nowait(None)
                return
            except asyncio.QueueFull:
                queue.get_nowait()

    def _watch(self, watcher: _StoreWatcher) -> None:
        assert self._loop is not None
        try:
            while not self._stop.wait(self.poll_s):
                try:
                    events = watcher.poll()
                except Exception:  # printed, never lost; the next poll tries again
                    print("dexdash events: store poll failed:", file=sys.stderr)
                    traceback.print_exc()
                    self._stop.wait(1.0)
                    continue
                if events:
                    try:
                        self._loop.call_soon_threadsafe(self.publish, events)
                    except RuntimeError:  # the loop has closed
                        return
        finally:
            watcher.close()


async def sse_stream(hub: EventHub, *, heartbeat_s: float) -> AsyncIterator[str]:
    """The text/event-stream body of one client: events as they come, heartbeats between.
    Ends when the hub stops or drops the client; a client that disconnects cancels it."""
    queue = hub.subscribe()
    try:
        yield "retry: 2000\n: connected\n\n"
        while True:
            try:
                text = await asyncio.wait_for(queue.get(), timeout=heartbeat_s)
            except asyncio.TimeoutError:  # builtin TimeoutError only from 3.11
                yield ": heartbeat\n\n"
                continue
            if text is None:
                return
            yield text
    finally:
        hub.unsubscribe(queue)
