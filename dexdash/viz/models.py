"""The MuJoCo models the viewer draws, built once per model id from an episode's env_args."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from dexdash.viz.channel import model_id

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv

__all__ = ["ModelCache", "ViewModel", "quat_to_mat"]

MAX_MODELS = 8


@dataclass(frozen=True, eq=False)
class ViewModel:
    """A model the viewer can draw, with an env of it to turn stored states into poses."""

    model_id: str
    env: BimanualEnv  # without cameras
    task: str
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def model(self) -> mujoco.MjModel:
        return self.env.model


class ModelCache:
    """Envs built with `make_env_from_args`, kept for the last `max_models` model ids."""

    def __init__(self, max_models: int = MAX_MODELS) -> None:
        self._max = max(1, int(max_models))
        self._models: OrderedDict[str, ViewModel] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, wanted_id: str, env_args: dict[str, Any]) -> ViewModel:
        """The model `wanted_id`, built from `env_args` the first time it is asked for."""
        with self._lock:
            found = self._models.get(wanted_id)
            if found is not None:
                self._models.move_to_end(wanted_id)
                return found
        built = _build(wanted_id, env_args, model_xml=None, first_state=None)
        return self._keep(built)

    def for_recording(
        self, env_args: dict[str, Any], model_xml: str | None, first_state: np.ndarray
    ) -> ViewModel:
        """The model a recording was made with: its stored MJCF when it has one."""
        if model_xml is not None:
            wanted = model_id(model_xml)
            with self._lock:
                found = self._models.get(wanted)
            if found is not None:
                return found
        else:
            wanted = None
        built = _build(wanted, env_args, model_xml=model_xml, first_state=first_state)
        return self._keep(built)

    def _keep(self, built: ViewModel) -> ViewModel:
        with self._lock:
            kept = self._models.setdefault(built.model_id, built)
            self._models.move_to_end(built.model_id)
            if kept is not built:  # another thread built it meanwhile
                built.env.close()
            while len(self._models) > self._max:
                _, dropped = self._models.popitem(last=False)
                dropped.env.close()
            return kept

    def close(self) -> None:
        with self._lock:
            while self._models:
                _, dropped = self._models.popitem()
                dropped.env.close()


def _build(
    wanted_id: str | None,
    env_args: dict[str, Any],
    *,
    model_xml: str | None,
    first_state: np.ndarray | None,
) -> ViewModel:
    from dexdash.sim.bimanual_env import BimanualEnv

    # No cameras or point clouds: the viewer only needs kinematics.
    sim_args = _simulated(env_args)
    kwargs = {**sim_args["env_kwargs"], "camera_names": [], "pointcloud": False}
    env = BimanualEnv(sim_args["env_name"], **kwargs)
    if model_xml is not None and first_state is not None:
        env.reset_to({"states": first_state, "model": model_xml})  # loads that MJCF if it differs
    actual_id = model_id(env.get_state()["model"])
    return ViewModel(model_id=wanted_id or actual_id, env=env, task=str(env.name))


def _simulated(env_args: dict[str, Any]) -> dict[str, Any]:
    """The simulator's env_args of an episode: a robot agent's episodes (env_kwargs with
    `robot`) are drawn on the sim scene of their task (the sim driver's own model), never by
    connecting to the robot."""
    import inspect

    from dexdash.sim.bimanual_env import BimanualEnv

    kwargs = env_args.get("env_kwargs") or {}
    if "robot" not in kwargs:
        return env_args
    allowed = inspect.signature(BimanualEnv).parameters
    kept = {k: v for k, v in kwargs.items() if k in allowed}
    return {**env_args, "env_kwargs": kept}


def quat_to_mat(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4), wxyz."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
