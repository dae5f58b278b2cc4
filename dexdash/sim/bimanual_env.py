"""`BimanualEnv`: the MuJoCo bimanual LEAP environment, with robomimic's env contract."""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from dexdash.contract import (
    ACTION_DIM,
    ACTION_SLICES,
    CONTROL_DT_S,
    DEXDASH_ENV_TYPE,
    LEFT_HAND_SLICE,
    LEFT_POS_SLICE,
    LEFT_QUAT_SLICE,
    OBS_EEF_HAND,
    OBS_EEF_POS,
    OBS_EEF_QUAT,
    OBS_POINTCLOUD,
    PANDA_HOME_QPOS,
    RIGHT_HAND_SLICE,
    RIGHT_POS_SLICE,
    RIGHT_QUAT_SLICE,
    SIDES,
    image_obs_key,
)
from dexdash.env import check_cameras, check_render_args
from dexdash.errors import ActionError, SimulationError
from dexdash.perturbation import check_perturb
from dexdash.sim import hand, robot, robot_visuals, workcell
from dexdash.sim.constants import PHYSICS_DT_S, SUBSTEPS
from dexdash.sim.ik import DifferentialIK, StackedIK, as_slice, clip
from dexdash.sim.options import SimEnvOptions
from dexdash.sim.perturb import SceneChanges, add_distractors
from dexdash.sim.stability import instability
from dexdash.sim.tasks import make_task

# Where a commanded palm position may be, per axis, in the world frame (metres). The table
# top is at workcell.TABLE_TOP_Z_M; the arm bases stand on its back edge at x = 0.
WORKSPACE_LO_M = np.array([0.05, -0.8, workcell.TABLE_TOP_Z_M + 0.0])
WORKSPACE_HI_M = np.array([1.0, 0.8, workcell.TABLE_TOP_Z_M + 0.85])

# Both sides' palm positions, quaternions and hand targets: each one run of the action.
_BOTH_POS = slice(RIGHT_POS_SLICE.start, LEFT_POS_SLICE.stop)
_BOTH_QUATS = slice(RIGHT_QUAT_SLICE.start, LEFT_QUAT_SLICE.stop)
_BOTH_HANDS = slice(RIGHT_HAND_SLICE.start, LEFT_HAND_SLICE.stop)
assert SIDES == ("right", "left") and RIGHT_POS_SLICE.stop == LEFT_POS_SLICE.start
assert RIGHT_QUAT_SLICE.stop == LEFT_QUAT_SLICE.start
assert RIGHT_HAND_SLICE.stop == LEFT_HAND_SLICE.start
_QUATS = (RIGHT_QUAT_SLICE, LEFT_QUAT_SLICE)
_BOTH_WORKSPACE_LO_M = np.tile(WORKSPACE_LO_M, 2)
_BOTH_WORKSPACE_HI_M = np.tile(WORKSPACE_HI_M, 2)
# Everything the next step depends on: time, qpos, qvel, act, the solver's warm start, the
# mocap poses (task fixtures) and the held controls. Enough for bit-identical replay.
STATE_SPEC = (
    mujoco.mjtState.mjSTATE_FULLPHYSICS
    | mujoco.mjtState.mjSTATE_WARMSTART
    | mujoco.mjtState.mjSTATE_MOCAP_POS
    | mujoco.mjtState.mjSTATE_MOCAP_QUAT
    | mujoco.mjtState.mjSTATE_CTRL
    | mujoco.mjtState.mjSTATE_USERDATA  # what a task tracks over the episode
)


class BimanualEnv:
    """Two Panda arms with LEAP hands at a table, commanded by DexCap's 46-dim action.

    The action is absolute: right and left palm positions (world frame, metres), their wxyz
    quaternions, then 16 right and 16 left hand joint targets in `hand_convention`. It is
    held for one 50 ms control step (25 physics steps of 2 ms).
    """

    rollout_exceptions: tuple[type[Exception], ...] = (SimulationError,)
    action_dimension: int = ACTION_DIM
    options = SimEnvOptions  # the kwargs below, typed (checked before an env is built)

    def __init__(
        self,
        task: str = "lift_box",
        *,
        hand_convention: str = "dexcap",
        objects: str = "train",
        camera_names: Sequence[str] = (),
        camera_height: int = 128,
        camera_width: int = 128,
        pointcloud: bool = False,
        pointcloud_camera: str = "agentview",
        pointcloud_points: int = 1024,
        real: bool = False,
        robot_visual: str = "meshes",
        perturb: Mapping[str, Any] | None = None,
        seed: int | None = None,
    ) -> None:
        self.task = make_task(task, objects=objects)
        self._tracks_steps = self.task.tracks_steps()
        self.hand_convention = hand.check_convention(hand_convention)
        check_cameras(*camera_names, pointcloud_camera)
        if camera_height <= 0 or camera_width <= 0:
            raise ValueError(f"camera size must be positive, got {camera_height}x{camera_width}")
        if pointcloud_points <= 0:
            raise ValueError(f"pointcloud_points must be positive, got {pointcloud_points}")
        self.camera_names = tuple(camera_names)
        self.camera_height = int(camera_height)
        self.camera_width = int(camera_width)
        self.pointcloud = bool(pointcloud)
        self.pointcloud_camera = pointcloud_camera
        self.pointcloud_points = int(pointcloud_points)
        self.real = bool(real)
        self.robot_visual = robot_visuals.check_robot_visual(robot_visual)
        self._env_kwargs: dict[str, Any] = {
            "hand_convention": self.hand_convention,
            "objects": objects,
            "camera_names": list(self.camera_names),
            "camera_height": self.camera_height,
            "camera_width": self.camera_width,
            "pointcloud": self.pointcloud,
            "pointcloud_camera": self.pointcloud_camera,
            "pointcloud_points": self.pointcloud_points,
            "real": self.real,
            "robot_visual": self.robot_visual,
        }
        # The perturbation factors the env applies at each reset (`dexdash.sim.perturb`);
        # an unperturbed env's kwargs do not name them.
        self._changes: SceneChanges | None = None
        add = None
        if perturb:
            values = check_perturb("perturb", perturb)
            self._env_kwargs["perturb"] = values
            cameras = (*self.camera_names, *([pointcloud_camera] if self.pointcloud else []))
            self._changes = SceneChanges(values, cameras=cameras)
            add = functools.partial(add_distractors, n=self._changes.distractors)
        self._xml: str | None = None
        if add is None:  # the same model as every env of these arguments: a copy of it
            self._spec, model, self._xml = _compiled(self.task.name, objects, self.robot_visual)
            model = copy.copy(model)
        else:
            self._spec, model = workcell.build_model(
                self.task, robot_visual=self.robot_visual, add=add
            )
        self._load_model(model)
        self._renderers: dict[tuple[int, int], Any] = {}
        self.seed(seed)
        self.reset()
        # The first reset() a user calls gets the seed's first scene, as after seed(s).
        self.seed(seed)

    # -- construction ---------------------------------------------------------------------

    def _load_model(self, model: mujoco.MjModel) -> None:
        assert model.opt.timestep == PHYSICS_DT_S
        self.model = model
        self.data = mujoco.MjData(model)
        self.task.bind(model)
        if self._changes is not None:
            self._changes.bind(model)
        self._ik = {
            side: DifferentialIK(
                model,
                site=f"{side}_palm",
                joints=robot.arm_joint_names(side),
                home_qpos=PANDA_HOME_QPOS,
            )
            for side in SIDES
        }
        self._arm_qpos_adr = {side: self._ik[side].qpos_adr for side in SIDES}
        self._arm_act = {
            side: np.array([model.actuator(n).id for n in robot.arm_joint_names(side)])
            for side in SIDES
        }
        self._hand_qpos_adr = {
            side: np.array([int(model.joint(n).qposadr[0]) for n in robot.hand_joint_names(side)])
            for side in SIDES
        }
        self._hand_act = {
            side: np.array([model.actuator(n).id for n in robot.hand_joint_names(side)])
            for side in SIDES
        }
        self._hand_lo = {s: model.actuator_ctrlrange[self._hand_act[s], 0].copy() for s in SIDES}
        self._hand_hi = {s: model.actuator_ctrlrange[self._hand_act[s], 1].copy() for s in SIDES}
        self._palm_site = {side: model.site(f"{side}_palm").id for side in SIDES}
        self._state_size = mujoco.mj_stateSize(model, STATE_SPEC)
        # What a step reads and writes, looked up once: both sides' hand actuators, limits
        # and joints in the action's order, both arms' actuators and their IK, solved as
        # one stack, and views of `data`'s arrays.
        self._hands_act = as_slice(np.concatenate([self._hand_act[s] for s in SIDES]))
        self._hands_lo = np.concatenate([self._hand_lo[s] for s in SIDES])
        self._hands_hi = np.concatenate([self._hand_hi[s] for s in SIDES])
        self._hands_qpos_adr = np.concatenate([self._hand_qpos_adr[s] for s in SIDES])
        self._arms_act = as_slice(np.concatenate([self._arm_act[s] for s in SIDES]))
        self._arms_ik = StackedIK([self._ik[side] for side in SIDES], [self.data] * len(SIDES))
        self._ctrl, self._qpos = self.data.ctrl, self.data.qpos
        self._warnings = self.data.warning.number  # each warning's count

    # -- robomimic env contract -----------------------------------------------------------

    @property
    def name(self) -> str:
        return self.task.name

    def seed(self, seed: int | None) -> None:
        """Reseed the initial-state sampler and the point-cloud subsampler.

        The subsampler and the perturbation factors have generators of their own, so a run
        with a point cloud, or perturbed, samples the same scenes as one without.
        """
        self._rng = np.random.default_rng(seed)
        self._cloud_rng = np.random.default_rng(None if seed is None else [seed, 1])
        self._perturb_rng = np.random.default_rng(None if seed is None else [seed, 2])

    def reset(self) -> dict[str, np.ndarray]:
        """Arms at home, hands open, task objects sampled from the seeded generator (and the
        env's perturbation factors drawn for the episode)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for side in SIDES:
            d.qpos[self._arm_qpos_adr[side]] = PANDA_HOME_QPOS
            d.ctrl[self._arm_act[side]] = PANDA_HOME_QPOS
            d.ctrl[self._hand_act[side]] = 0.0
        changes = self._changes
        if changes is None:
            self.task.sample(self._rng, m, d)
        else:  # the same draws, the objects' ranges scaled; then the model perturbed
            self.task.sample(changes.task_draws(self._rng), m, d)  # type: ignore[arg-type]
            changes.apply(m, d, self._perturb_rng)
        mujoco.mj_forward(m, d)
        self._success = False
        self._n_steps = 0
        return self.get_observation()

    def reset_to(self, state: dict[str, Any]) -> dict[str, np.ndarray]:
        """Restore a state from `get_state()` (robomimic's playback contract)."""
        xml = state.get("model")
        if xml is not None and xml != self.model_xml:
            self._load_model(robot_visuals.model_from_xml(xml))
            self._xml = xml
        states = np.asarray(state["states"], dtype=np.float64).ravel()
        if states.size != self._state_size:
            raise ValueError(
                f"state has {states.size} values; this model's state has {self._state_size}"
            )
        mujoco.mj_setState(self.model, self.data, states, STATE_SPEC)
        mujoco.mj_forward(self.model, self.data)
        self._success = False
        return self.get_observation()

    def get_state(self) -> dict[str, Any]:
        """The full integration state (time, qpos, qvel, warm start, ctrl, mocap, ...)."""
        states = np.empty(self._state_size)
        mujoco.mj_getState(self.model, self.data, states, STATE_SPEC)
        return {"states": states, "model": self.model_xml}

    @property
    def model_xml(self) -> str:
        if self._xml is None:
            self._xml = self._spec.to_xml()
        return self._xml

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]:
        """Hold `action` for one control step; returns (obs, reward, done, info)."""
        act, quat_norms = _checked_action(action)
        m, d, ctrl = self.model, self.data, self._ctrl
        # Both sides at once where each value is computed alone (clipping, the hands' units).
        pos = act[_BOTH_POS]
        pos_c = clip(pos, _BOTH_WORKSPACE_LO_M, _BOTH_WORKSPACE_HI_M)
        clipped_workspace = int(np.count_nonzero(pos_c != pos))
        quats = [act[sl] / norm for sl, norm in zip(_QUATS, quat_norms, strict=True)]
        targets = self._arms_ik.solve(pos_c.reshape(2, 3), quats)
        ctrl[self._arms_act] = targets.reshape(-1)
        q_hand = hand.to_sim(act[_BOTH_HANDS], self.hand_convention)
        q_hand_c = clip(q_hand, self._hands_lo, self._hands_hi)
        clipped_hand = int(np.count_nonzero(q_hand_c != q_hand))
        ctrl[self._hands_act] = q_hand_c
        start_s = d.time  # a diverged step resets it
        mujoco.mj_step(m, d, nstep=SUBSTEPS)
        if (unstable := instability(self._warnings, self._qpos)) is not None:
            raise SimulationError(
                f"physics diverged at control step {self._n_steps} (from t = {start_s:.3f} s): "
                f"{unstable}"
            )
        # Fresh kinematics for the observation and the next IK step (no collision pass).
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        if self._tracks_steps:  # the poses are fresh, the contacts the last substep's
            self.task.after_step(d)
        self._n_steps += 1
        success = (not self.real) and self.task.is_success(d)
        self._success = self._success or success
        info = {
            "clipped_workspace": clipped_workspace,
            "clipped_hand": clipped_hand,
            "success": success,
        }
        return self.get_observation(), float(success), bool(success), info

    def is_success(self) -> dict[str, bool]:
        """robomimic's success dict; a real-robot stand-in never judges success itself."""
        if self.real:
            return {"task": False}
        return {"task": bool(self.task.is_success(self.data))}

    def get_observation(self) -> dict[str, np.ndarray]:
        d = self.data
        eef_pos = np.empty(6)
        eef_quat = np.empty(8)
        self._arms_ik.site_poses_into(eef_pos.reshape(2, 3), eef_quat.reshape(2, 4))
        eef_hand = self._hand_values()
        obs = {OBS_EEF_POS: eef_pos, OBS_EEF_QUAT: eef_quat, OBS_EEF_HAND: eef_hand}
        obs.update(self.task.object_obs(d))
        for cam in self.camera_names:
            obs[image_obs_key(cam)] = self.render(
                height=self.camera_height, width=self.camera_width, camera_name=cam
            )
        if self.pointcloud:
            obs[OBS_POINTCLOUD] = self.render_pointcloud()
        return obs

    @property
    def renders_in_step(self) -> bool:
        """Whether `step` renders (camera images, a point cloud): a GL context belongs to
        the thread that made it current, so such steps stay on the env's own thread."""
        return bool(self.camera_names) or bool(self.pointcloud)

    def render(
        self,
        mode: str = "rgb_array",
        height: int = 256,
        width: int = 256,
        camera_name: str = "agentview",
    ) -> np.ndarray:
        """An RGB frame (uint8, height x width x 3) from one of the env's cameras."""
        check_render_args(mode, camera_name)
        renderer = self._renderer(height, width)
        renderer.update_scene(self.data, camera=camera_name)
        return renderer.render()

    def render_pointcloud(self) -> np.ndarray:
        """The colored cloud (N x 6 float32: world xyz, rgb in [0, 1]) of the table workspace
        seen by `pointcloud_camera`, from one depth and one color render at the camera size."""
        from dexdash.sim.render import render_colored_pointcloud

        return render_colored_pointcloud(
            self._renderer(self.camera_height, self.camera_width),
            self.model,
            self.data,
            camera=self.pointcloud_camera,
            n_points=self.pointcloud_points,
            rng=self._cloud_rng,
        )

    def _renderer(self, height: int, width: int) -> mujoco.Renderer:
        key = (int(height), int(width))
        if key not in self._renderers:
            self._renderers[key] = mujoco.Renderer(self.model, height=key[0], width=key[1])
        return self._renderers[key]

    def serialize(self) -> dict[str, Any]:
        """robomimic's env_args: enough for `make_env_from_args` to build the same env."""
        return {
            "env_name": self.task.name,
            "type": DEXDASH_ENV_TYPE,
            "env_kwargs": dict(self._env_kwargs),
        }

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    # -- helpers for experts and tools ----------------------------------------------------

    def hold_action(self) -> np.ndarray:
        """The action that holds the present palm poses and hand joint angles."""
        action = np.empty(ACTION_DIM)
        poses = action[_BOTH_POS].reshape(2, 3), action[_BOTH_QUATS].reshape(2, 4)
        self._arms_ik.site_poses_into(*poses)
        action[_BOTH_HANDS] = self._hand_values()
        return action

    def _hand_values(self) -> np.ndarray:
        """Both hands' joint angles in `hand_convention`, right then left (a new array)."""
        return hand.from_sim(self._qpos[self._hands_qpos_adr], self.hand_convention)

    @property
    def control_dt_s(self) -> float:
        return CONTROL_DT_S

    def scene(self) -> BimanualEnv:
        """The MuJoCo scene the live viewer draws: this env's own model and data."""
        return self

    def __repr__(self) -> str:
        return f"BimanualEnv(task={self.task.name!r}, real={self.real})"


@functools.cache
def _compiled(
    task: str, objects: str, robot_visual: str
) -> tuple[mujoco.MjSpec, mujoco.MjModel, str]:
    """The compiled model of a task's workcell and its XML, built once per process: a batch's
    rows (and every episode's env of a worker) copy it (a copy steps bit for bit as the model
    compiled again, in a fraction of the time). Never handed out itself: resets perturb and
    tasks may change their env's model."""
    spec, model = workcell.build_model(make_task(task, objects=objects), robot_visual=robot_visual)
    return spec, model, spec.to_xml()


def check_action(action: Any) -> np.ndarray:
    """The action as a float64 (46,) array, or an ActionError that says what is wrong."""
    return _checked_action(action)[0]


def _checked_action(action: Any) -> tuple[np.ndarray, tuple[float, float]]:
    """`check_action`'s array and the norms of its right and left quaternions."""
    try:
        act = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ActionError(
            f"action must be a numeric array of shape ({ACTION_DIM},): {exc}"
        ) from None
    if act.shape != (ACTION_DIM,):
        raise ActionError(
            f"action must have shape ({ACTION_DIM},) (the DexCap bimanual layout), got {act.shape}"
        )
    if not np.isfinite(act).all():
        bad = [
            f"{name} [{sl.start}:{sl.stop}]"
            for name, sl in ACTION_SLICES.items()
            if not np.isfinite(act[sl]).all()
        ]
        raise ActionError(f"action holds NaN or infinity in {', '.join(bad)}")
    norms = []
    for name, sl in (("right_quat", RIGHT_QUAT_SLICE), ("left_quat", LEFT_QUAT_SLICE)):
        quat = act[sl]
        norm = math.sqrt(quat.dot(quat))  # `np.linalg.norm(quat)`, bit for bit
        if norm < 1e-8:
            raise ActionError(f"action {name} [{sl.start}:{sl.stop}] is a zero quaternion")
        norms.append(norm)
    return act, (norms[0], norms[1])
