"""The env's perturbation factors (`dexdash.perturbation.FACTORS` whose `where` is "env"),
applied to a `BimanualEnv`'s MuJoCo model and data at each reset.

`SceneChanges` holds the model's own values (masses, frictions, lights, cameras, the
table's colour) and, after the task has placed its objects, sets the perturbed ones, drawn
from the env's perturbation generator (seeded by the episode's seed, apart from the task's
generator: the task's scene of a seed is the control's). `object_pose_scale` acts through
`ScaledDraws`, the task generator as the task sees it; distractors are bodies added to the
spec before it compiles (`add_distractors`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import mujoco
import numpy as np

from dexdash.perturbation import env_part
from dexdash.sim import workcell
from dexdash.sim.tasks.base import FreeBody

__all__ = ["DISTRACTOR_PREFIX", "ScaledDraws", "SceneChanges", "add_distractors"]

DISTRACTOR_PREFIX = "distractor_"
# Where distractors may stand (world, metres): the table's front half, between the hands.
DISTRACTOR_X_M = (0.38, 0.72)
DISTRACTOR_Y_M = (-0.32, 0.32)
DISTRACTOR_HALF_M = 0.02  # a 4 cm cube
# How far a distractor's centre stays from a task object's and from another distractor's.
DISTRACTOR_CLEARANCE_M = 0.09
_PLACEMENT_TRIES = 200


class ScaledDraws:
    """The task's generator with its uniform draws scaled about each range's centre by
    `scale`: the same draws in the same order (a seed's scene is the control's, widened or
    narrowed); integer draws (which object) pass through."""

    def __init__(self, rng: np.random.Generator, scale: float) -> None:
        self._rng = rng
        self.scale = float(scale)

    def uniform(self, low: float = 0.0, high: float = 1.0, size: Any = None) -> Any:
        drawn = self._rng.uniform(low, high, size)
        centre = (np.asarray(low) + np.asarray(high)) / 2.0
        return centre + (drawn - centre) * self.scale

    def integers(self, *args: Any, **kwargs: Any) -> Any:
        return self._rng.integers(*args, **kwargs)


def add_distractors(spec: mujoco.MjSpec, n: int) -> None:
    """Add `n` small free cubes (placed at each reset by `SceneChanges`)."""
    for i in range(n):
        name = f"{DISTRACTOR_PREFIX}{i}"
        body = spec.worldbody.add_body(
            name=name, pos=[0.5, 0.0, workcell.TABLE_TOP_Z_M + DISTRACTOR_HALF_M + 0.5 + 0.1 * i]
        )
        body.add_freejoint(name=f"{name}_joint")
        body.add_geom(
            name=f"{name}_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[DISTRACTOR_HALF_M] * 3,
            mass=0.05,
            **workcell.world_geom_kw([0.3, 0.55, 0.85, 1]),
        )


def _unit(rng: np.random.Generator, size: int = 3) -> np.ndarray:
    v = rng.normal(size=size)
    return v / np.linalg.norm(v)


def _turned(
    rng: np.random.Generator, angle_deg: float, axis: np.ndarray | None = None
) -> np.ndarray:
    """A wxyz rotation by `angle_deg` about `axis` (a random one when None)."""
    quat = np.empty(4)
    mujoco.mju_axisAngle2Quat(quat, _unit(rng) if axis is None else axis, np.deg2rad(angle_deg))
    return quat


class SceneChanges:
    """The env factors of one env (`perturb`: every factor's value; those of the loop are
    ignored here), bound to its compiled model by `bind`, applied by `apply` at each reset.

    `cameras` are the cameras the policy sees through (its image and point-cloud cameras).
    """

    def __init__(self, perturb: Mapping[str, Any], *, cameras: Sequence[str]) -> None:
        # The env's factors are numbers (only a loop factor takes an object).
        self.values: dict[str, float] = {
            name: float(cast(float, value)) for name, value in env_part(perturb).items()
        }
        self.cameras = tuple(dict.fromkeys(cameras))
        self.pose_scale = float(self.values.get("object_pose_scale", 1.0))
        self.distractors = int(self.values.get("distractors", 0))

    def bind(self, model: mujoco.MjModel) -> None:
        """Keep the model's own values (what each reset perturbs afresh)."""
        free = [
            int(model.jnt_bodyid[j])
            for j in range(model.njnt)
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
        ]
        names = [model.body(b).name for b in free]
        self._objects = np.array(
            [b for b, n in zip(free, names, strict=True) if not n.startswith(DISTRACTOR_PREFIX)],
            dtype=int,
        )
        self._task_bodies = [FreeBody.bind(model, model.joint(int(model.body_jntadr[b])).name)
                             for b in self._objects]  # fmt: skip
        self._distractors = [
            FreeBody.bind(model, f"{DISTRACTOR_PREFIX}{i}_joint") for i in range(self.distractors)
        ]
        self._mass = model.body_mass.copy()
        self._inertia = model.body_inertia.copy()
        self._friction = model.geom_friction.copy()
        self._light = (model.light_diffuse.copy(), model.light_ambient.copy(),
                       model.light_specular.copy(), model.light_dir.copy())  # fmt: skip
        self._headlight = (model.vis.headlight.diffuse.copy(), model.vis.headlight.ambient.copy())
        self._cams = np.array([model.camera(c).id for c in self.cameras], dtype=int)
        self._cam_pos = model.cam_pos.copy()
        self._cam_quat = model.cam_quat.copy()
        self._table = model.geom("table").id
        self._table_rgba = model.geom_rgba[self._table].copy()

    def task_draws(self, rng: np.random.Generator) -> np.random.Generator | ScaledDraws:
        """What the task samples its scene from."""
        return rng if self.pose_scale == 1.0 else ScaledDraws(rng, self.pose_scale)

    def apply(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """Set this episode's perturbed values (the task has placed its objects in `data`);
        every draw comes from `rng`, in the same order whatever the values."""
        get = self.values.get
        mass = float(get("object_mass_scale", 1.0))
        model.body_mass[:] = self._mass
        model.body_inertia[:] = self._inertia
        model.body_mass[self._objects] *= mass
        model.body_inertia[self._objects] *= mass
        model.geom_friction[:] = self._friction * float(get("friction_scale", 1.0))
        light = float(get("light_scale", 1.0))
        diffuse, ambient, specular, direction = self._light
        model.light_diffuse[:] = diffuse * light
        model.light_ambient[:] = ambient * light
        model.light_specular[:] = specular * light
        model.vis.headlight.diffuse[:] = self._headlight[0] * light
        model.vis.headlight.ambient[:] = self._headlight[1] * light
        shift = float(get("light_shift", 0.0))
        for i in range(model.nlight):
            axis = np.cross(direction[i], _unit(rng))  # square to the direction: it tilts
            axis /= np.linalg.norm(axis)
            turned = np.empty(3)
            mujoco.mju_rotVecQuat(turned, direction[i], _turned(rng, shift, axis))
            model.light_dir[i] = turned
        shift_m = float(get("camera_shift_m", 0.0))
        rotate = float(get("camera_rotate_deg", 0.0))
        for cam in self._cams:
            model.cam_pos[cam] = self._cam_pos[cam] + shift_m * _unit(rng)
            quat = np.empty(4)
            mujoco.mju_mulQuat(quat, self._cam_quat[cam], _turned(rng, rotate))
            model.cam_quat[cam] = quat
        blend = float(get("table_color", 0.0))
        colour = rng.uniform(0.0, 1.0, 3)
        model.geom_rgba[self._table, :3] = (1 - blend) * self._table_rgba[:3] + blend * colour
        self._place_distractors(data, rng)

    def _place_distractors(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        taken = [body.pos(data)[:2].copy() for body in self._task_bodies]
        z_m = workcell.TABLE_TOP_Z_M + DISTRACTOR_HALF_M
        for body in self._distractors:
            for _ in range(_PLACEMENT_TRIES):
                xy = np.array([rng.uniform(*DISTRACTOR_X_M), rng.uniform(*DISTRACTOR_Y_M)])
                if all(np.linalg.norm(xy - t) >= DISTRACTOR_CLEARANCE_M for t in taken):
                    break
            taken.append(xy)
            body.place(data, (xy[0], xy[1], z_m), yaw_rad=rng.uniform(-np.pi, np.pi))
