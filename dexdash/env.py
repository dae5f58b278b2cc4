"""The env contract the rollout code runs against, and the one place envs are built.

`Env` is robomimic's env interface as dexdash uses it (seed, reset, step, state, success,
render, serialize), which both the simulator (`dexdash.sim.BimanualEnv`) and the real robot
behind a robot agent (`dexdash.robot.RealBimanualEnv`) implement. What only some envs can do
is a capability protocol of its own, asked with a function rather than probed with
`hasattr`:

- `scene_of(env)`: a MuJoCo scene the live viewer can draw (`HasScene`): the simulator's
  own model, or a robot agent's twin; None for hardware that sends no model;
- `timing_of(env)`: a robot agent's timing and safety figures of the last episode
  (`HasTiming`); None for the simulator.

`make_env(task, **kwargs)` / `make_env_from_args(env_args)` build either env (a `robot`
address in the kwargs means the real robot), so `dexdash.sim` never imports
`dexdash.robot`; `check_env_args` validates env args without building anything.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ValidationError

from dexdash.contract import CAMERAS, DEXDASH_ENV_TYPE
from dexdash.errors import SpecError, UnknownNameError

if TYPE_CHECKING:
    import mujoco

    from dexdash.robot.episode_timing import EpisodeTiming

__all__ = [
    "Env",
    "HasScene",
    "HasTiming",
    "MujocoScene",
    "Observation",
    "check_cameras",
    "check_env_args",
    "check_render_args",
    "env_options",
    "make_env",
    "make_env_from_args",
    "scene_of",
    "timing_of",
]

Observation = Mapping[str, np.ndarray]
StepResult = tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]


class Env(Protocol):
    """An environment episodes run in: robomimic's contract, plus what dexdash reads.

    `real` envs are judged by an operator, never by `is_success`; a type in
    `rollout_exceptions` raised by `step` ends the episode as an exception (counted), any
    other exception propagates. `serialize()` is robomimic's `env_args`, which
    `make_env_from_args` builds the same env from.
    """

    real: bool
    rollout_exceptions: tuple[type[Exception], ...]
    action_dimension: int

    @property
    def name(self) -> str: ...

    @property
    def control_dt_s(self) -> float: ...

    def seed(self, seed: int | None) -> None: ...

    def reset(self) -> dict[str, np.ndarray]: ...

    def reset_to(self, state: dict[str, Any]) -> dict[str, np.ndarray]: ...

    def step(self, action: np.ndarray) -> StepResult: ...

    def get_state(self) -> dict[str, Any]: ...

    def get_observation(self) -> dict[str, np.ndarray]: ...

    def is_success(self) -> dict[str, bool]: ...

    def render(
        self,
        mode: str = "rgb_array",
        height: int = 256,
        width: int = 256,
        camera_name: str = "agentview",
    ) -> np.ndarray: ...

    def hold_action(self) -> np.ndarray: ...

    def serialize(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


def check_cameras(*names: str) -> None:
    """UnknownNameError for the first of `names` that is not one of the env's cameras."""
    for name in names:
        if name not in CAMERAS:
            raise UnknownNameError("camera", name, CAMERAS)


def check_render_args(mode: str, camera_name: str) -> None:
    """What `Env.render` takes: mode `rgb_array` and one of the env's cameras."""
    if mode != "rgb_array":
        raise ValueError(f"render mode {mode!r} is not supported; valid: rgb_array")
    check_cameras(camera_name)


class MujocoScene(Protocol):
    """A MuJoCo model and its posed data: what the live viewer draws."""

    @property
    def model(self) -> mujoco.MjModel: ...

    @property
    def data(self) -> mujoco.MjData: ...

    @property
    def model_xml(self) -> str: ...

    def serialize(self) -> dict[str, Any]: ...


@runtime_checkable
class HasScene(Protocol):
    """An env with a scene to draw (None when it has none, e.g. hardware without a twin)."""

    def scene(self) -> MujocoScene | None: ...


@runtime_checkable
class HasTiming(Protocol):
    """An env that measures its episodes' timing (a robot agent: latency, drops, clamps)."""

    def episode_timing(self) -> EpisodeTiming: ...


def scene_of(env: object) -> MujocoScene | None:
    """The scene the live viewer can draw for `env`, or None."""
    return env.scene() if isinstance(env, HasScene) else None


def timing_of(env: object) -> EpisodeTiming | None:
    """A robot agent's figures of `env`'s last episode, or None for other envs."""
    return env.episode_timing() if isinstance(env, HasTiming) else None


def _env_class(env_kwargs: Mapping[str, Any]) -> type:
    if env_kwargs.get("robot") is not None:
        from dexdash.robot.real_env import RealBimanualEnv

        return RealBimanualEnv
    from dexdash.sim.bimanual_env import BimanualEnv

    return BimanualEnv


def make_env(task: str, **env_kwargs: Any) -> Env:
    """Build the environment of `task` (one of `dexdash.sim.task_names()`); kwargs as `BimanualEnv`.

    With `robot="HOST:PORT"` in the kwargs it is the real robot served by that agent
    (`dexdash.robot.RealBimanualEnv`, same contract and observation keys).
    """
    from dexdash.sim.tasks import task_names

    if task not in task_names():
        raise UnknownNameError("task", task, task_names())
    env_class = _env_class(env_kwargs)
    if env_kwargs.get("robot") is None:
        env_kwargs.pop("robot", None)
    env: Env = env_class(task=task, **env_kwargs)
    return env


def _check_type(env_args: Mapping[str, Any]) -> None:
    from dexdash.sim.tasks import task_names

    missing = [k for k in ("env_name", "env_kwargs") if k not in env_args]
    if missing:
        raise ValueError(f"env_args lacks {', '.join(missing)}; needs env_name, type, env_kwargs")
    env_type = env_args.get("type", DEXDASH_ENV_TYPE)
    if env_type != DEXDASH_ENV_TYPE:
        raise ValueError(
            f"env_args type {env_type!r} is not a dexdash env (type {DEXDASH_ENV_TYPE}); "
            f"dexdash evaluates its own tasks: {', '.join(task_names())}"
        )


def make_env_from_args(env_args: Mapping[str, Any], **overrides: Any) -> Env:
    """Rebuild an env from `env.serialize()` (robomimic's `env_args` / `env_metadata`)."""
    _check_type(env_args)
    kwargs = {**env_args["env_kwargs"], **overrides}
    return make_env(env_args["env_name"], **kwargs)


def env_options(env_kwargs: Mapping[str, Any]) -> type[BaseModel]:
    """The typed kwargs of the env `env_kwargs` build: the robot env's with a `robot`
    address, else the simulator's (without importing either env)."""
    if env_kwargs.get("robot") is not None:
        from dexdash.robot.real_env import RealEnvOptions

        return RealEnvOptions
    from dexdash.sim.options import SimEnvOptions

    return SimEnvOptions


def _options_error(exc: ValidationError, options: type[BaseModel]) -> SpecError:
    problems, unknown = [], False
    for error in exc.errors():
        where = ".".join(str(part) for part in error["loc"]) or "env_kwargs"
        if error["type"] == "extra_forbidden":
            unknown = True
            problems.append(f"{where}: not a kwarg of this env")
        else:
            problems.append(f"{where}: {error['msg']} (got {error.get('input')!r})")
    message = "--env_kwargs: " + "; ".join(problems)
    if unknown:
        message += f"; the env takes: {', '.join(options.model_fields)}"
    return SpecError(message)


def check_env_args(env_args: Mapping[str, Any]) -> None:
    """Raise SpecError unless `make_env_from_args(env_args)` would accept these kwargs: their
    names, types, ranges and choices (the env's `options` model), without building it."""
    try:
        _check_type(env_args)
    except ValueError as exc:
        raise SpecError(f"--env: {exc}") from None
    kwargs = env_args["env_kwargs"]
    if not isinstance(kwargs, Mapping):
        raise SpecError(f"--env_kwargs must be a dict; got {type(kwargs).__name__}")
    kwargs = dict(kwargs)
    if kwargs.get("robot") is None:
        kwargs.pop("robot", None)
    options = env_options(kwargs)
    try:
        options.model_validate(kwargs)
    except ValidationError as exc:
        raise _options_error(exc, options) from None
    from dexdash.sim.tasks import check_objects

    try:
        check_objects(env_args["env_name"], kwargs.get("objects", "train"))
    except ValueError as exc:
        raise SpecError(f"--env_kwargs objects: {exc}") from None
