"""`EpisodeFeed`: the worker's side of the live viewer.

A worker makes one feed and, for each episode it runs, a hook:
`feed.episode(env, job_id=..., episode_index=...)` returns a `FeedHook` (a
`dexdash.rollout.EpisodeHook`) to pass to `run_episode(..., hooks=[hook])`. It publishes the
env's body poses after `reset()` and after each step (capped at `max_hz`), with the step
count, reward, return and success so far, and a last frame when the episode ends. When the
episode's observations hold camera images or a point cloud, it sends them too, a few times a
second (`dexdash.viz.observations`: one datagram per key, PNG or a compact cloud). Code that
steps an env itself calls the hook's methods and uses it as a context manager (the last frame
is sent on exit). The env is never wrapped.

Publishing never raises into the rollout and never waits: see `PosePublisher`. Should the
feed itself fail (a bug), the traceback is printed once and the feed goes quiet; the
episode runs on.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from dexdash.closing import Closing
from dexdash.rollout.hooks import EpisodeHook
from dexdash.viz.channel import (
    DEFAULT_MAX_HZ,
    MAX_DATAGRAM_BYTES,
    FrameError,
    FrameMeta,
    PosePublisher,
    frame_bytes,
    model_id,
)
from dexdash.viz.observations import DEFAULT_OBS_HZ, ObsPublisher

if TYPE_CHECKING:
    from dexdash.env import Env, MujocoScene

__all__ = ["EpisodeFeed", "FeedHook"]


class EpisodeFeed(Closing):
    """Publishes the poses of the episodes a worker runs to the viewer at `address`."""

    def __init__(
        self,
        address: tuple[str, int],
        *,
        worker: str,
        max_hz: float = DEFAULT_MAX_HZ,
        obs_hz: float = DEFAULT_OBS_HZ,
    ) -> None:
        self.worker = str(worker)
        self.address = address
        self.max_hz = max_hz
        self.obs_hz = obs_hz
        self.publisher = PosePublisher(address, max_hz=max_hz)
        self._obs_publisher: ObsPublisher | None = None  # made for the first vision episode
        self._broken = False
        self._rows: dict[int, EpisodeFeed] = {}

    def row(self, index: int) -> EpisodeFeed:
        """The feed of batch row `index` (its own publisher and rate cap, named
        "<worker> row <index>"): the viewer takes a worker's new episode for the end of its
        previous one, and the rows of a batch run theirs at once."""
        feed = self._rows.get(index)
        if feed is None:
            name = f"{self.worker} row {index}"
            feed = EpisodeFeed(self.address, worker=name, max_hz=self.max_hz, obs_hz=self.obs_hz)
            self._rows[index] = feed
        return feed

    def episode(self, env: object, *, job_id: str, episode_index: int) -> FeedHook:
        """The hook that publishes `env`'s frames as episode `episode_index` of `job_id`
        (`env` has a scene to show: `dexdash.env.scene_of`)."""
        from dexdash.env import scene_of

        scene = scene_of(env)
        if scene is None:
            raise FrameError(f"{env!r} has no MuJoCo scene for the viewer to show")
        n_body = int(scene.model.nbody)
        if frame_bytes(n_body, 0) > MAX_DATAGRAM_BYTES:
            raise FrameError(
                f"{env!r} has {n_body} bodies; their poses do not fit one datagram "
                f"({MAX_DATAGRAM_BYTES} bytes)"
            )
        meta = FrameMeta(
            job_id=str(job_id),
            episode_index=int(episode_index),
            worker=self.worker,
            model_id=model_id(scene.model_xml),
            env_args=scene.serialize(),
        )
        meta_bytes = len(meta.encode())
        if frame_bytes(n_body, meta_bytes) > MAX_DATAGRAM_BYTES:
            raise FrameError(
                f"episode {job_id}/{episode_index}: {meta_bytes} bytes of frame meta (job id, "
                f"worker name, env_args) leave no room for the poses in one datagram"
            )
        return FeedHook(self, scene, meta)

    def _send(self, hook: FeedHook, *, ended: bool = False, force: bool = False) -> None:
        if self._broken:
            return
        try:
            self.publisher.publish(
                hook.meta,
                hook.scene.data,
                step=hook.step,
                reward=hook.reward,
                return_=hook.return_,
                success=hook.success,
                ended=ended,
                force=force,
            )
        except Exception:
            self._fail()

    def _send_obs(self, hook: FeedHook, obs: Mapping[str, Any], *, step: int, force: bool) -> None:
        if self._broken:
            return
        try:
            publisher = self._obs_publisher
            if publisher is None:
                publisher = self._obs_publisher = ObsPublisher(self.address, max_hz=self.obs_hz)
            publisher.publish(hook.meta, obs, step=step, force=force)
        except Exception:
            self._fail()

    @property
    def obs_publisher(self) -> ObsPublisher | None:
        """The publisher of camera images and point clouds, once an episode had them."""
        return self._obs_publisher

    def _fail(self) -> None:
        self._broken = True
        print(
            "dexdash viewer feed stopped publishing (episodes run on):\n" + traceback.format_exc(),
            file=sys.stderr,
        )

    def close(self) -> None:
        for feed in self._rows.values():
            feed.close()
        self.publisher.close()
        if self._obs_publisher is not None:
            self._obs_publisher.close()


class FeedHook(EpisodeHook):
    """One episode's publisher (see `EpisodeFeed.episode`)."""

    def __init__(self, feed: EpisodeFeed, scene: MujocoScene, meta: FrameMeta) -> None:
        self.feed = feed
        self.scene = scene
        self.meta = meta
        self.step = 0
        self.reward = 0.0
        self.return_ = 0.0
        self.success = False
        self._ended = False
        self._has_vision: bool | None = None  # None: not known before the first observation

    def after_reset(self, env: Env) -> None:
        self.step = 0
        self.reward = self.return_ = 0.0
        self.success = False
        self._ended = False
        self.feed._send(self, force=True)  # a new episode shows at once

    def after_step(self, env: Env, step: int, reward: float, info: Mapping[str, Any]) -> None:
        if self.feed._broken:
            return
        try:
            self.step = step + 1
            self.reward = float(reward)
            self.return_ += self.reward
            self.success = self.success or bool(info.get("success", False))
        except Exception:
            self.feed._fail()
            return
        self.feed._send(self)  # the publisher's rate cap decides whether it goes out

    def after_observation(self, env: Env, step: int, obs: Mapping[str, Any]) -> None:
        if self._has_vision is False:
            return  # a low-dim episode: its obs never hold images (decided on the first)
        if self._has_vision is None:
            from dexdash.viz.observations import vision_keys

            self._has_vision = bool(vision_keys(obs))
            if not self._has_vision:
                return
        # The reset's observation shows at once; later ones at the publisher's rate.
        self.feed._send_obs(self, obs, step=step, force=step == 0)

    def after_episode(self, env: Env) -> None:
        self._end()

    def __enter__(self) -> FeedHook:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._end()

    def _end(self) -> None:
        if not self._ended:
            self._ended = True
            self.feed._send(self, ended=True, force=True)
