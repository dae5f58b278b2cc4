"""Server-sent events: job, episode and prompt changes, pushed to every `GET /api/events`
client.

One `EventHub` per app follows the store's change feed (`Store.changes()`, see
`dexdash.jobs.feed`) in a thread of its own, every `poll_s`, and publishes each change as an
event whose data is the change as its Public model (`dexdash.api.schemas`), or as it is:

- `job` (`JobEventPublic`): `{"id", "status", "error", "progress": {...counts}}`;
- `episode` (`EpisodeEventPublic`): `{"job_id", "index", "status", "attempts", "worker",
  "success", "verdict", "label_source"}`;
- `prompt` (`dexdash.jobs.feed.PromptChange`): `{"id", "job_id", "episode_index", "kind",
  "status", "answer", "answered_by"}` (status `pending`, `answered` or `withdrawn`).

Each client has a bounded queue; a client that falls that far behind is disconnected (it
reconnects and re-reads the state). The changes of the jobs of a duel that runs blind at a
robot are held back (`dexdash.api.blinding`): the latest of each job, episode and prompt is
sent once the duel has ended, so a dashboard shows their final state. The stream sends a
comment as a heartbeat every `heartbeat_s`, so proxies keep it open and a gone client is
noticed. The feed stops following a job once the job and its episodes have ended, so the
one later change, a label corrected over the API, is published by that route
(`publish_threadsafe`, with the same payload builders: `job_event`, `episode_event`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import threading
import traceback
from collections.abc import AsyncIterator
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from dexdash.api.redact import redact
from dexdash.api.schemas import EpisodeEventPublic, JobEventPublic
from dexdash.jobs.feed import Change, EpisodeChange, JobChange

if TYPE_CHECKING:
    from dexdash.jobs import EpisodeRow, Store
    from dexdash.jobs.feed import ChangeFeed

__all__ = ["Event", "EventHub", "episode_event", "event_of", "job_event", "sse_stream"]

QUEUE_SIZE = 10_000


@dataclass(frozen=True)
class Event:
    """One server-sent event: its type (`job`, `episode`, `prompt`) and JSON data."""

    kind: str
    data: dict[str, Any]

    def encode(self, event_id: int) -> str:
        payload = json.dumps(self.data, separators=(",", ":"))
        return f"id: {event_id}\nevent: {self.kind}\ndata: {payload}\n\n"


def job_event(job: JobChange) -> Event:
    return Event("job", JobEventPublic.model_validate(job, from_attributes=True).model_dump())


def episode_event(episode: EpisodeChange | EpisodeRow) -> Event:
    """The `episode` event of a change from the feed, or of a row read from the store."""
    public = EpisodeEventPublic.model_validate(episode, from_attributes=True)
    return Event("episode", public.model_dump())


def event_of(change: Change) -> Event:
    """The event that publishes `change`."""
    if isinstance(change, JobChange):
        return job_event(change)
    if isinstance(change, EpisodeChange):
        return episode_event(change)
    return Event("prompt", asdict(change))  # every field of a prompt is public


class EventHub:
    """Follows `store`'s changes (in a thread of its own) and fans them out to the
    subscribers' queues on the event loop that started it."""

    def __init__(self, store: Store, *, poll_s: float = 0.1, redacted: bool = False) -> None:
        self.store = store
        self.poll_s = float(poll_s)
        # The stream needs no token: on a server with one, a job's error is told as
        # `dexdash.api.redact` tells it (GET /api/jobs/{id} with the token has it whole).
        self.redacted = redacted
        self._subscribers: set[asyncio.Queue[str | None]] = set()
        self._next_id = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # The latest change of each job, episode and prompt a blind duel hides, in order.
        self._held: dict[tuple[Any, ...], Change] = {}

    async def start(self, *, follow: bool = True) -> None:
        """Read the store's present state (no events for it) and start watching; without
        `follow` (a read-only server: nothing changes), only heartbeats are sent."""
        self._loop = asyncio.get_running_loop()
        if not follow:
            return
        feed = await asyncio.to_thread(self.store.changes)
        self._thread = threading.Thread(
            target=self._watch, args=(feed,), name="dexdash-events", daemon=True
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
            if self.redacted and event.kind == "job":
                event = Event(event.kind, {**event.data, "error": redact(event.data["error"])})
            elif self.redacted and event.kind == "episode":
                event = Event(event.kind, {**event.data, "worker": redact(event.data["worker"])})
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

    def _shown(self, changes: list[Change]) -> list[Change]:
        """`changes` but those of the jobs a blind duel hides while it runs
        (`dexdash.api.blinding`), which are held; and the held ones of the jobs it no longer
        hides (each as it last was), before them."""
        if not changes and not self._held:
            return changes
        blind = self.store.duels.blind()
        shown = [c for key, c in self._held.items() if _job_of(c) not in blind]
        self._held = {key: c for key, c in self._held.items() if _job_of(c) in blind}
        for change in changes:
            if _job_of(change) in blind:
                key = _key_of(change)
                self._held.pop(key, None)  # kept in the order of the latest changes
                self._held[key] = change
            else:
                shown.append(change)
        return shown

    def _watch(self, feed: ChangeFeed) -> None:
        assert self._loop is not None
        try:
            while not self._stop.wait(self.poll_s):
                try:
                    events = [event_of(change) for change in self._shown(feed.poll())]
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
            feed.close()


def _job_of(change: Change) -> str:
    return change.id if isinstance(change, JobChange) else change.job_id


def _key_of(change: Change) -> tuple[Any, ...]:
    """What a later change of the same thing replaces: its job, episode or prompt."""
    if isinstance(change, JobChange):
        return ("job", change.id)
    if isinstance(change, EpisodeChange):
        return ("episode", change.job_id, change.index)
    return ("prompt", change.id)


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
