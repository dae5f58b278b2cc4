"""The MuJoCo bimanual LEAP environment: `BimanualEnv`, the robot model, the workcell, and the
tasks with their scripted experts (`dexdash.sim.tasks`, one module a task).

Names are imported on first use, so `import dexdash.sim` stays light (no MuJoCo). Envs are
built with `dexdash.env.make_env` / `make_env_from_args`, which also build the real robot's.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from dexdash._lazy import lazy_exports

# MuJoCo chooses its OpenGL backend when it is first imported. Without a display, GLFW cannot
# open a context, so headless machines get EGL unless the user chose a backend. (The one
# import-time side effect of the package: it must happen before MuJoCo is imported.)
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv
    from dexdash.sim.tasks import task_names

__all__ = ["BimanualEnv", "task_names"]

_HOMES = {"BimanualEnv": "dexdash.sim.bimanual_env", "task_names": "dexdash.sim.tasks"}

__getattr__, __dir__ = lazy_exports(__name__, _HOMES)
