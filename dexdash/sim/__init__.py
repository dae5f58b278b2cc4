"""The MuJoCo bimanual LEAP environment."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

# MuJoCo chooses its OpenGL backend when it is first imported. Without a display, GLFW cannot
# open a context, so headless machines get EGL unless the user chose a backend.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

from dexdash.errors import UnknownNameError
from dexdash.sim.constants import DEXDASH_ENV_TYPE
from dexdash.sim.env import BimanualEnv
from dexdash.sim.scene import TASKS

if TYPE_CHECKING:
    from dexdash.robot.env import RealBimanualEnv

__all__ = ["TASKS", "BimanualEnv", "make_env", "make_env_from_args"]


def make_env(task: str, **env_kwargs: Any) -> BimanualEnv | RealBimanualEnv:
    """Build the environment of `task` (one of `TASKS`); kwargs as `BimanualEnv`.

    With `robot="HOST:PORT"` in the kwargs it is the real robot served by that agent
    (`dexdash.robot.RealBimanualEnv`, same contract and observation keys).
    """
    if task not in TASKS:
        raise UnknownNameError("task", task, TASKS)
    if env_kwargs.get("robot") is not None:
        from dexdash.robot.env import RealBimanualEnv

        return RealBimanualEnv(task=task, **env_kwargs)
    env_kwargs.pop("robot", None)
    return BimanualEnv(task, **env_kwargs)


def make_env_from_args(env_args: dict[str, Any], **overrides: Any) -> BimanualEnv | RealBimanualEnv:
    """Rebuild an env from `env.serialize()` (robomimic's `env_args` / `env_metadata`)."""
    missing = [k for k in ("env_name", "env_kwargs") if k not in env_args]
    if missing:
        raise ValueError(f"env_args lacks {', '.join(missing)}; needs env_name, type, env_kwargs")
    env_type = env_args.get("type", DEXDASH_ENV_TYPE)
    if env_type != DEXDASH_ENV_TYPE:
        raise ValueError(
            f"env_args type {env_type!r} is not a dexdash env (type {DEXDASH_ENV_TYPE}); "
            f"dexdash evaluates its own tasks: {', '.join(TASKS)}"
        )
    kwargs = {**env_args["env_kwargs"], **overrides}
    return make_env(env_args["env_name"], **kwargs)
