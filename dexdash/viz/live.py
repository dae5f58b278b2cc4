"""`LiveEpisodes`: the running episodes the viewer knows of, from the frames it receives;
`LiveObservations`: the newest camera images and point cloud each of them sent."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

from dexdash.viz.channel import EpisodeKey, PoseFrame
from dexdash.viz.observations import ObsFrame

__all__ = ["STALE_AFTER_S", "LiveEpisode", "LiveEpisodes", "LiveObservations"]

# An episode that sent nothing for this long is no longer listed as running (its end
# frame may have been dropped, or its worker died).
STALE_AFTER_S = 10.0
# Episodes kept after they end, so that a browser showing one keeps its last frame.
KEEP_ENDED = 256


@dataclass(frozen=True, eq=False)
class LiveEpisode:
    """An episode seen on the channel: its newest frame and when it was first and last seen."""

    latest: PoseFrame
    first_seen_s: float
    last_seen_s: float
    ended: bool

    @property
    def key(self) -> EpisodeKey:
        return self.latest.key

    @property
    def worker(self) -> str:
        return self.latest.meta.worker


class LiveEpisodes:
    """Thread-safe record of episodes by key; `version` changes when the running set does."""

    def __init__(self, *, stale_after_s: float = STALE_AFTER_S) -> None:
        self.stale_after_s = float(stale_after_s)
        self._episodes: OrderedDict[EpisodeKey, LiveEpisode] = OrderedDict()
        self._by_worker: dict[str, EpisodeKey] = {}
        self._lock = threading.Lock()
        self._running_keys: tuple[EpisodeKey, ...] = ()
        self.version = 0

    def add(self, frame: PoseFrame, now_s: float) -> None:
        """Record `frame`, received at `now_s` (monotonic seconds)."""
        key = frame.key
        with self._lock:
            old = self._episodes.get(key)
            same_worker = old is not None and old.worker == frame.meta.worker
            if old is not None and same_worker and frame.seq <= old.latest.seq:
                return  # datagrams can arrive late or out of order; keep the newest
            # A re-queued episode runs again (another worker, or the same one later).
            new_run = old is None or not same_worker or (old.ended and not frame.ended)
            # A worker runs one episode at a time: its new episode ends its previous one.
            previous = self._by_worker.get(frame.meta.worker)
            if previous is not None and previous != key and previous in self._episodes:
                ep = self._episodes[previous]
                if not ep.ended:
                    self._episodes[previous] = LiveEpisode(
                        ep.latest, ep.first_seen_s, ep.last_seen_s, ended=True
                    )
            self._by_worker[frame.meta.worker] = key
            first = now_s if new_run or old is None else old.first_seen_s
            self._episodes[key] = LiveEpisode(frame, first, now_s, ended=frame.ended)
            self._episodes.move_to_end(key)
            self._prune()
            self._refresh_running(now_s)

    def get(self, key: EpisodeKey) -> LiveEpisode | None:
        with self._lock:
            return self._episodes.get(key)

    def running(self, now_s: float) -> list[LiveEpisode]:
        """The episodes that have not ended or gone quiet, newest (latest start) first."""
        with self._lock:
            self._refresh_running(now_s)
            eps = [self._episodes[k] for k in self._running_keys]
        return sorted(eps, key=lambda e: e.first_seen_s, reverse=True)

    def newest(self, now_s: float) -> LiveEpisode | None:
        running = self.running(now_s)
        return running[0] if running else None

    def is_running(self, episode: LiveEpisode, now_s: float) -> bool:
        """Not ended, and heard from within `stale_after_s`."""
        return not episode.ended and now_s - episode.last_seen_s <= self.stale_after_s

    def _refresh_running(self, now_s: float) -> None:
        keys = tuple(sorted(k for k, e in self._episodes.items() if self.is_running(e, now_s)))
        if keys != self._running_keys:
            self._running_keys = keys
            self.version += 1

    def _prune(self) -> None:
        ended = [k for k, e in self._episodes.items() if e.ended]
        for k in ended[: max(0, len(ended) - KEEP_ENDED)]:
            del self._episodes[k]


# Episodes whose newest camera images and clouds are kept (the newest episodes to send one).
KEEP_OBSERVED = 64


class LiveObservations:
    """Thread-safe newest observation frame of each (episode, key), for the last
    `KEEP_OBSERVED` episodes that sent one."""

    def __init__(self, *, keep: int = KEEP_OBSERVED) -> None:
        self._keep = max(1, int(keep))
        self._episodes: OrderedDict[EpisodeKey, dict[str, ObsFrame]] = OrderedDict()
        self._lock = threading.Lock()

    def add(self, frame: ObsFrame) -> None:
        key = frame.meta.key
        with self._lock:
            frames = self._episodes.get(key)
            if frames is None:
                frames = self._episodes[key] = {}
            old = frames.get(frame.key)
            if old is not None and old.meta.worker == frame.meta.worker and frame.seq <= old.seq:
                return  # late or out of order; keep the newest
            frames[frame.key] = frame
            self._episodes.move_to_end(key)
            while len(self._episodes) > self._keep:
                self._episodes.popitem(last=False)

    def get(self, key: EpisodeKey, obs_key: str) -> ObsFrame | None:
        with self._lock:
            return self._episodes.get(key, {}).get(obs_key)

    def of(self, key: EpisodeKey) -> dict[str, ObsFrame]:
        """The newest frame of each of the episode's keys (empty: none was received)."""
        with self._lock:
            return dict(self._episodes.get(key, {}))
