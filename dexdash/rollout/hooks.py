"""`EpisodeHook`: what `run_episode` tells of an episode while it runs.

A hook is told when the env has been reset, before and after every control step, of each
observation the policy is given, and when the episode has ended (however it ended). The
server's cancel check is a `before_step` that raises; the live viewer's feed publishes the
poses `after_reset` and `after_step`, and the camera images and point cloud (a few times a
second) `after_observation`.
Hooks are passed to `run_episode(..., hooks=[...])`: the env is never wrapped.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dexdash.env import Env

__all__ = ["BeforeStep", "EpisodeHook"]


class EpisodeHook:
    """Override what you need; each method does nothing by default."""

    def after_reset(self, env: Env) -> None:
        """The env has been seeded and reset; no step has been taken."""

    def before_step(self, env: Env, step: int) -> None:
        """Before control step `step` (0-based). Raising ends the episode with that error
        (a type in `env.rollout_exceptions` is counted as a rollout exception)."""

    def after_step(self, env: Env, step: int, reward: float, info: Mapping[str, Any]) -> None:
        """Control step `step` has been taken (`env.step`'s reward and info)."""

    def after_observation(self, env: Env, step: int, obs: Mapping[str, Any]) -> None:
        """The observation after `step` control steps (0: the reset's), as `env` returned
        it; the hook must not change it (the policy reads the same arrays)."""

    def after_episode(self, env: Env) -> None:
        """The episode has ended (the horizon, success, done, a stop, or an error)."""


class BeforeStep(EpisodeHook):
    """A hook that calls `check()` before every control step (it raises to stop)."""

    def __init__(self, check: Callable[[], None]) -> None:
        self._check = check

    def before_step(self, env: Env, step: int) -> None:
        self._check()
