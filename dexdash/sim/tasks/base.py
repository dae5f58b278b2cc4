"""What a task is: the `Task` base class, the `Expert` it may provide, and `FreeBody`, a
task object on a free joint (the box, the can), added to a spec by `add_free_body`;
`Fixture`, one on a mocap body (the bowl, the basket); `LiftTask`, a task that is done once
its one object is lifted."""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np

from dexdash.contract import OBS_OBJECT_POS, OBS_OBJECT_QUAT
from dexdash.sim.rotations import yaw_quat
from dexdash.sim.workcell import TABLE_TOP_Z_M

if TYPE_CHECKING:
    import mujoco

    from dexdash.sim.bimanual_env import BimanualEnv
    from dexdash.sim.tasks.objects import TableObject


class Expert(Protocol):
    """A scripted demonstrator of one env: `start_episode()` after each `env.reset()`, then
    one action (46,) per observation."""

    def start_episode(self) -> None: ...
    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray: ...


class Task(abc.ABC):
    """A task set in the workcell: it adds its objects to the spec, samples their initial
    poses from the env's seeded generator, reports its object observations and judges
    success from the simulator state alone.

    Every concrete subclass defined in a module of `dexdash.sim.tasks` is a task, found by
    its `name`; the env builds it with no arguments, or, for a task with `object_sets`,
    with `objects`, the name of one of them (the env's `objects` option).
    """

    name: ClassVar[str]
    description: ClassVar[str]  # one sentence, shown in the dashboard's task picker
    default_horizon: ClassVar[int]  # control steps
    extra_obs_keys: ClassVar[tuple[str, ...]] = ()  # beyond object_pos and object_quat
    # The names of the task's object sets (`dexdash.contract.OBJECT_SETS`), or none: a
    # task without sets has one fixed set of objects, which is `train`.
    object_sets: ClassVar[tuple[str, ...]] = ()
    # The reasons an operator may tag a failed episode with (free tags are allowed too).
    failure_tags: ClassVar[tuple[str, ...]] = (
        "missed grasp",
        "dropped object",
        "collision",
        "timeout",
        "unsafe",
    )

    @abc.abstractmethod
    def add_objects(self, spec: mujoco.MjSpec) -> None:
        """Add the task's bodies to the spec of the robot in the workcell."""

    @abc.abstractmethod
    def bind(self, model: mujoco.MjModel) -> None:
        """Look up the compiled model's addresses of the task's bodies."""

    @abc.abstractmethod
    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Set the initial poses of the task's objects, drawn from `rng`."""

    @abc.abstractmethod
    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """The task's observations: `object_pos`, `object_quat` and its `extra_obs_keys`."""

    @abc.abstractmethod
    def is_success(self, data: mujoco.MjData) -> bool:
        """Whether the present state solves the task."""

    def after_step(self, data: mujoco.MjData) -> None:
        """Called by the env after each control step, before success is judged: a task that
        tracks something over the episode updates it here, in `data.userdata` so that it is
        part of the env's state (`mj_resetData` zeroes it at each reset)."""
        return  # most tasks judge the present state alone

    def expert(self, env: BimanualEnv) -> Expert:
        """The scripted expert that solves this task in `env` (a task without one leaves
        this as it is: `dexdash.sim.tasks.make_expert` then says which tasks have one)."""
        raise NotImplementedError(f"task {self.name!r} has no scripted expert")

    @classmethod
    def tracks_steps(cls) -> bool:
        """Whether the task defines `after_step` (the env calls it only then)."""
        return cls.after_step is not Task.after_step

    @classmethod
    def has_expert(cls) -> bool:
        """Whether the task defines `expert`."""
        return cls.expert is not Task.expert


@dataclass(frozen=True)
class Fixture:
    """A task fixture on a mocap body (the bowl, the basket), by its mocap index: it stands
    on the table where the task puts it, and moves only when put elsewhere."""

    mocap_id: int

    @classmethod
    def bind(cls, model: mujoco.MjModel, body: str) -> Fixture:
        return cls(int(model.body(body).mocapid[0]))

    def place_at_random(
        self, data: mujoco.MjData, rng: np.random.Generator, region: TableRegion
    ) -> None:
        """Stand it on the table at a pose drawn from `region` (turned only when the region
        draws a yaw)."""
        x, y, yaw = region.draw(rng)
        data.mocap_pos[self.mocap_id] = (x, y, TABLE_TOP_Z_M)
        if region.yaw_range_rad is not None:
            data.mocap_quat[self.mocap_id] = yaw_quat(yaw)

    def pos(self, data: mujoco.MjData) -> np.ndarray:
        """Its position (world, metres): a view into `data.mocap_pos`."""
        return data.mocap_pos[self.mocap_id]

    def quat(self, data: mujoco.MjData) -> np.ndarray:
        """Its orientation (wxyz): a view into `data.mocap_quat`."""
        return data.mocap_quat[self.mocap_id]


class LiftTask(Task):
    """A task with one free object to lift (`lifted`, the body `body_name`): it starts at a
    pose drawn from `region`, and the task is done once the object's centre is
    `lift_height_m` above its rest height."""

    body_name: ClassVar[str]
    region: TableRegion
    lift_height_m: float

    @property
    @abc.abstractmethod
    def lifted(self) -> TableObject:
        """The object to lift."""

    def bind(self, model: mujoco.MjModel) -> None:
        self._lifted = FreeBody.bind(model, f"{self.body_name}_joint")

    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._lifted.place_at_random(data, rng, self.region, self.lifted.rest_z_m)

    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return self._lifted.obs(data)

    def is_success(self, data: mujoco.MjData) -> bool:
        return bool(self._lifted.pos(data)[2] >= self.lifted.rest_z_m + self.lift_height_m)


def add_free_body(
    spec: mujoco.MjSpec, name: str, *, pos: Sequence[float], **geom: Any
) -> mujoco.MjsBody:
    """Add a task object on a free joint to the spec: body `name` at `pos`, its joint
    `<name>_joint` (which `FreeBody.bind` finds) and its geom `<name>_geom`, made of the
    keyword arguments `geom`. Returns the body, for more geoms."""
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_joint")
    body.add_geom(name=f"{name}_geom", **geom)
    return body


@dataclass(frozen=True)
class TableRegion:
    """Where a task object or fixture is put at random: x and y (world, metres) drawn
    uniformly from their ranges, in that order, then the yaw about the world z (radians;
    none drawn without `yaw_range_rad`)."""

    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]
    yaw_range_rad: tuple[float, float] | None = None

    def draw(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """x, y and the yaw (0 without `yaw_range_rad`), drawn from `rng`."""
        x = rng.uniform(*self.x_range_m)
        y = rng.uniform(*self.y_range_m)
        yaw = 0.0 if self.yaw_range_rad is None else rng.uniform(*self.yaw_range_rad)
        return x, y, yaw


@dataclass(frozen=True)
class FreeBody:
    """A task object on a free joint, by the address of its joint's 7 qpos values
    (position, then wxyz quaternion)."""

    qpos_adr: int

    @classmethod
    def bind(cls, model: mujoco.MjModel, joint: str) -> FreeBody:
        return cls(int(model.joint(joint).qposadr[0]))

    def place(self, data: mujoco.MjData, pos: Sequence[float], *, yaw_rad: float) -> None:
        """Put the body at `pos` (world, metres), turned by `yaw_rad` about the world z."""
        data.qpos[self.qpos_adr : self.qpos_adr + 3] = pos
        data.qpos[self.qpos_adr + 3 : self.qpos_adr + 7] = yaw_quat(yaw_rad)

    def place_at_random(
        self, data: mujoco.MjData, rng: np.random.Generator, region: TableRegion, z_m: float
    ) -> None:
        """Put the body at a pose drawn from `region`, at height `z_m`."""
        x, y, yaw = region.draw(rng)
        self.place(data, (x, y, z_m), yaw_rad=yaw)

    def pos(self, data: mujoco.MjData) -> np.ndarray:
        """The body's position (world, metres): a view into `data.qpos`."""
        return data.qpos[self.qpos_adr : self.qpos_adr + 3]

    def obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """`object_pos` and `object_quat`, copies."""
        return {
            OBS_OBJECT_POS: data.qpos[self.qpos_adr : self.qpos_adr + 3].copy(),
            OBS_OBJECT_QUAT: data.qpos[self.qpos_adr + 3 : self.qpos_adr + 7].copy(),
        }
