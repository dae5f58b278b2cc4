"""`EpisodeFeed`: the worker's side of the live viewer.

A worker makes one feed, `watch(env)`es each env it loads, and runs each episode inside
`with feed.episode(env, job_id=..., episode_index=...)`. The feed then publishes the env's
body poses after `reset()` and after each `step()` (capped at `max_hz`), with the step
count, reward, return and success so far, and a last frame when the episode ends.

Publishing never raises into the rollout and never waits: see `PosePublisher`. Should the
feed itself fail (a bug), the traceback is printed once and the feed goes quiet; the
episode runs on.
"""

from __future__ import annotations

import contextlib
import sys
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from dexdash.viz.channel import (
    DEFAULT_MAX_HZ,
    MAX_DATAGRAM_BYTES,
    FrameError,
    FrameMeta,
    PosePublisher,
    frame_bytes,
    model_id,
)

__all__ = ["EpisodeFeed"]

_WATCHED = "_dexdash_viz_feed"


@dataclass(eq=False)
class _Current:
    env: Any
    meta: FrameMeta
    step: int = 0
    reward: float = 0.0
    return_: float = 0.0
    success: bool = False


class EpisodeFeed:
    """Publishes the poses of the episode a worker runs to the viewer at `address`."""

    def __init__(
        self, address: tuple[str, int], *, worker: str, max_hz: float = DEFAULT_MAX_HZ
    ) -> None:
        self.worker = str(worker)
        self.publisher = PosePublisher(address, max_hz=max_hz)
        self._current: _Current | None = None
        self._broken = False

    def watch(self, env: Any) -> None:
        """Hook `env.reset` and `env.step` (of this instance) so that they publish while an
        episode of this env is current. Watching an env twice is a no-op."""
        if getattr(env, _WATCHED, None) is self:
            return
        n_body = int(env.model.nbody)
        if frame_bytes(n_body, 0) > MAX_DATAGRAM_BYTES:
            raise FrameError(
                f"{env!r} has {n_body} bodies; their poses do not fit one datagram "
                f"({MAX_DATAGRAM_BYTES} bytes)"
            )
        reset, step = env.reset, env.step

        def published_reset(*args: Any, **kwargs: Any) -> Any:
            obs = reset(*args, **kwargs)
            self._on_reset(env)
            return obs

        def published_step(action: Any) -> Any:
            out = step(action)
            self._on_step(env, out)
            return out

        env.reset = published_reset
        env.step = published_step
        setattr(env, _WATCHED, self)

    @contextlib.contextmanager
    def episode(self, env: Any, *, job_id: str, episode_index: int) -> Iterator[None]:
        """Publish `env`'s frames as episode `episode_index` of `job_id` while inside."""
        if getattr(env, _WATCHED, None) is not self:
            self.watch(env)
        meta = FrameMeta(
            job_id=str(job_id),
            episode_index=int(episode_index),
            worker=self.worker,
            model_id=model_id(env.model_xml),
            env_args=env.serialize(),
        )
        meta_bytes = len(meta.encode())
        if frame_bytes(int(env.model.nbody), meta_bytes) > MAX_DATAGRAM_BYTES:
            raise FrameError(
                f"episode {job_id}/{episode_index}: {meta_bytes} bytes of frame meta (job id, "
                f"worker name, env_args) leave no room for the poses in one datagram"
            )
        self._current = _Current(env, meta)
        try:
            yield
        finally:
            current, self._current = self._current, None
            if current is not None:
                self._send(current, ended=True, force=True)

    def _on_reset(self, env: Any) -> None:
        current = self._current
        if current is None or current.env is not env:
            return
        current.step = 0
        current.reward = current.return_ = 0.0
        current.success = False
        self._send(current, force=True)  # a new episode shows at once

    def _on_step(self, env: Any, out: Any) -> None:
        current = self._current
        if current is None or current.env is not env or self._broken:
            return
        try:
            _, reward, _, info = out
            current.step += 1
            current.reward = float(reward)
            current.return_ += current.reward
            current.success = current.success or bool(info.get("success", False))
        except Exception:
            self._fail()
            return
        self._send(current)  # the publisher's rate cap decides whether it goes out

    def _send(self, current: _Current, *, ended: bool = False, force: bool = False) -> None:
        if self._broken:
            return
        try:
            self.publisher.publish(
                current.meta,
                current.env.data,
                step=current.step,
                reward=current.reward,
                return_=current.return_,
                success=current.success,
                ended=ended,
                force=force,
            )
        except Exception:
            self._fail()

    def _fail(self) -> None:
        self._broken = True
        print(
            "dexdash viewer feed stopped publishing (episodes run on):\n" + traceback.format_exc(),
            file=sys.stderr,
        )

    def close(self) -> None:
        self.publisher.close()

    def __enter__(self) -> EpisodeFeed:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
