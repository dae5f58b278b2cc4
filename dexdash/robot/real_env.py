"""`RealBimanualEnv`: a robot agent behind the same env contract as `BimanualEnv`.

The runner drives it exactly like the simulator: `seed`, `reset`, `step(46-dim action)`,
`get_state`, `is_success`, `serialize`. It is `real`, so episodes go through an operator,
who labels success. Its observations have the simulator's keys for the task (the `sim`
driver) or the robot keys (the hardware driver), in the env's hand convention.

A lost connection (agent killed, network down, heartbeat missed), a latched e-stop and a
driver fault raise the types in `rollout_exceptions`: the runner ends the episode as an
exception and records it; the next `reset()` reconnects (retrying for
`connect_timeout_s`) and, the operator having confirmed the episode, releases a latched
e-stop. `episode_timing()` gives the agent's figures of the episode (observation-to-action
latency, late actions dropped, late camera frames, clamps).

Images (`<camera>_image`) and the point cloud (`pointcloud`, (n, 6): world xyz, rgb in
[0, 1]) come from the agent's cameras; `observation_ages_s()` says how old each key of the
latest observation was when the agent sent it.
"""

from __future__ import annotations

import contextlib
import time
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from dexdash.contract import (
    ACTION_DIM,
    DEXDASH_ENV_TYPE,
    HAND_DOF,
    OBS_EEF_HAND,
    OBS_EEF_POS,
    OBS_EEF_QUAT,
    OBS_POINTCLOUD,
    SIDES,
    image_obs_key,
)
from dexdash.env import check_render_args
from dexdash.robot.address import parse_address
from dexdash.robot.client import DEFAULT_CONNECT_TIMEOUT_S, AgentConnection
from dexdash.robot.episode_timing import EpisodeTiming, TimingRecorder
from dexdash.robot.errors import RobotConnectionError, RobotDriverError, RobotEStopped
from dexdash.robot.safety import HAND_SLICES, POS_SLICES, QUAT_SLICES
from dexdash.sim import robot_visuals
from dexdash.sim.bimanual_env import check_action
from dexdash.sim.options import SharedEnvOptions
from dexdash.sim.tasks import make_task

DEFAULT_STEP_TIMEOUT_S = 10.0
# Homing a real arm takes seconds; the sim stand-in is instant.
DEFAULT_RESET_TIMEOUT_S = 120.0


class RealEnvOptions(SharedEnvOptions):
    """`RealBimanualEnv(robot, task, **kwargs)`'s kwargs: the simulator's, the robot agent's
    address (`HOST:PORT`), `real` true, and the connection's timeouts."""

    robot: Annotated[str, Field(min_length=3, max_length=300)]
    real: Literal[True] = True
    connect_timeout_s: Annotated[float, Field(gt=0, le=600)] = DEFAULT_CONNECT_TIMEOUT_S
    step_timeout_s: Annotated[float, Field(gt=0, le=600)] = DEFAULT_STEP_TIMEOUT_S
    reset_timeout_s: Annotated[float, Field(gt=0, le=600)] = DEFAULT_RESET_TIMEOUT_S


class RealBimanualEnv:
    """The robot served by the agent at `robot` ("HOST:PORT"), for `task`."""

    real = True
    rollout_exceptions: tuple[type[Exception], ...] = (
        RobotConnectionError,
        RobotEStopped,
        RobotDriverError,
    )
    action_dimension: int = ACTION_DIM
    options = RealEnvOptions

    def __init__(self, robot: str, task: str = "lift_box", **kwargs: Any) -> None:
        """`kwargs`: the fields of `RealEnvOptions` besides `robot`, checked by it (a
        pydantic ValidationError, a ValueError, names a bad one and what it takes)."""
        parse_address(robot)
        if not kwargs.get("real", True):
            raise ValueError(
                f"robot={robot!r} drives a real robot, so real must be true; drop real=false "
                "(or drop robot to run the simulator)"
            )
        # Of `robot_visual` only the name is checked: the robot's frames are its cameras',
        # and its twin is the model the agent sends (the sim driver's, drawn with meshes).
        options = RealEnvOptions(robot=robot, **kwargs)
        self.robot = robot
        self.task = make_task(task, objects=options.objects)  # the set the operator puts out
        self.objects = options.objects
        self.hand_convention = options.hand_convention
        self.connect_timeout_s = options.connect_timeout_s
        self.step_timeout_s = options.step_timeout_s
        self.reset_timeout_s = options.reset_timeout_s
        self._obs_kwargs: dict[str, Any] = {
            "camera_names": list(options.camera_names),
            "camera_height": options.camera_height,
            "camera_width": options.camera_width,
            "pointcloud": options.pointcloud,
            "pointcloud_camera": options.pointcloud_camera,
            "pointcloud_points": options.pointcloud_points,
        }
        self._frame_keys = tuple(image_obs_key(c) for c in options.camera_names) + (
            (OBS_POINTCLOUD,) if options.pointcloud else ()
        )
        self._obs_ages_s: dict[str, float] = {}
        self._next_seed = options.seed
        self._timing = TimingRecorder()
        self._n_steps = 0
        self._seq = 0
        self._conn: AgentConnection | None = None
        self._lost: str | None = None
        self._twin_model: tuple[str, Any, Any] | None = None
        self._twin_state: np.ndarray | None = None
        self._model_xml: str | None = None
        self._connect()

    # -- the connection

    def _connect(self) -> None:
        conn = AgentConnection.open(
            self.robot,
            role="control",
            hello={
                "client": "dexdash RealBimanualEnv",
                "task": self.task.name,
                "hand_convention": self.hand_convention,
                **self._obs_kwargs,
            },
            timeout_s=self.connect_timeout_s,
        )
        welcome = conn.welcome
        self.driver = str(welcome["driver"])
        self._hz = float(welcome["hz"])
        self.deadline_s = float(welcome["deadline_s"])
        self._model_xml = welcome.get("model_xml")
        conn.start_heartbeat(float(welcome["heartbeat_timeout_s"]) / 4)
        self._conn = conn
        self._lost = None
        self._take(conn.request({"type": "observe"}, timeout_s=self.step_timeout_s))

    def _request(self, message: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        if self._conn is None or self._conn.closed:
            raise RobotConnectionError(
                f"not connected to robot agent {self.robot} ({self._lost or 'closed'}); the next "
                "reset() reconnects"
            )
        try:
            return self._conn.request(message, timeout_s=timeout_s)
        except RobotConnectionError as exc:
            self._lost = str(exc)
            self._timing.mark_connection_lost()
            raise
        except RobotEStopped:
            self._timing.mark_estopped()
            raise

    def _take(self, reply: dict[str, Any]) -> dict[str, np.ndarray]:
        self._obs_id = int(reply["obs_id"])
        self._obs = dict(reply["obs"])
        self._state = np.asarray(reply["state"], dtype=np.float64)
        sent_s = float(reply.get("sent_s", 0.0))
        self._obs_ages_s = {k: sent_s - float(t) for k, t in reply.get("obs_times", {}).items()}
        frame_ages = [self._obs_ages_s[k] for k in self._frame_keys if k in self._obs_ages_s]
        self._timing.record_frames(frame_ages, late=bool(reply.get("late_frames")))
        return self._obs

    # -- robomimic env contract

    @property
    def name(self) -> str:
        return self.task.name

    def seed(self, seed: int | None) -> None:
        """The seed of the next reset (the sim stand-in samples its scene from it)."""
        self._next_seed = seed

    def reset(self) -> dict[str, np.ndarray]:
        """Reconnect if needed, bring the robot to its start pose (releasing a latched e-stop)."""
        if self._conn is None or self._conn.closed:
            self._connect()
        reply = self._request({"type": "reset", "seed": self._next_seed}, self.reset_timeout_s)
        self._next_seed = None
        self._timing.start()
        self._n_steps = 0
        self._seq = 0
        return self._take(reply)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]:
        """Send `action` (deadline-checked and clamped by the agent); one control period."""
        act = check_action(action)
        t0 = time.perf_counter()
        message = {
            "type": "step",
            "seq": self._seq,
            "action": act,
            "obs_id": self._obs_id,
            "sent_at": time.time(),
        }
        reply = self._request(message, self.step_timeout_s)
        self._seq += 1
        self._n_steps += 1
        step = reply["step"]
        self._timing.record(step, time.perf_counter() - t0)
        clamped = step["clamped"]
        info = {
            "dropped": bool(step["dropped"]),
            "late_frame": bool(step.get("late_frame", False)),
            "obs_to_action_s": float(step["age_s"]),
            "clamped_workspace": int(clamped["workspace"]),
            "clamped_speed": int(clamped["speed"]),
            "clamped_hand": int(clamped["hand"]),
            "success": False,
        }
        return self._take(reply), 0.0, False, info

    def get_observation(self) -> dict[str, np.ndarray]:
        return self._take(self._request({"type": "observe"}, self.step_timeout_s))

    def get_state(self) -> dict[str, Any]:
        """The state the agent sent with the latest observation (no round trip)."""
        return {"states": self._state.copy(), "model": self._model_xml}

    def reset_to(self, state: dict[str, Any]) -> dict[str, np.ndarray]:
        """Restore a recorded state: only the sim driver can."""
        states = np.asarray(state["states"], dtype=np.float64).ravel()
        return self._take(
            self._request({"type": "reset_to", "state": states}, self.reset_timeout_s)
        )

    def is_success(self) -> dict[str, bool]:
        """A real robot never judges success: the operator labels it."""
        return {"task": False}

    def render(
        self,
        mode: str = "rgb_array",
        height: int = 256,
        width: int = 256,
        camera_name: str = "agentview",
    ) -> np.ndarray:
        check_render_args(mode, camera_name)
        message = {
            "type": "render",
            "camera": camera_name,
            "height": int(height),
            "width": int(width),
        }
        return self._request(message, self.step_timeout_s)["image"]

    def serialize(self) -> dict[str, Any]:
        """env_args that `dexdash.env.make_env_from_args` rebuilds this env from."""
        return {
            "env_name": self.task.name,
            "type": DEXDASH_ENV_TYPE,
            "env_kwargs": {
                "robot": self.robot,
                "hand_convention": self.hand_convention,
                "objects": self.objects,
                **self._obs_kwargs,
                "real": True,
            },
        }

    def close(self) -> None:
        if self._conn is not None and not self._conn.closed:
            # Gone already or not, the agent holds the robot.
            with contextlib.suppress(RobotConnectionError):
                self._conn.request({"type": "bye"}, timeout_s=1.0)
            self._conn.close()

    # -- dexdash additions

    def episode_timing(self) -> EpisodeTiming:
        """The agent's figures of the episode since the last `reset()`."""
        return self._timing.result()

    def observation_ages_s(self) -> dict[str, float]:
        """Each key of the latest observation: how old its reading was when the agent sent
        it (seconds, agent clock; a camera frame's age includes the camera's latency)."""
        return dict(self._obs_ages_s)

    def hold_action(self) -> np.ndarray:
        """The action that holds the palm poses and hand joints of the latest observation."""
        obs = self._obs
        action = np.empty(ACTION_DIM)
        for k, side in enumerate(SIDES):
            action[POS_SLICES[side]] = obs[OBS_EEF_POS][3 * k : 3 * k + 3]
            action[QUAT_SLICES[side]] = obs[OBS_EEF_QUAT][4 * k : 4 * k + 4]
            action[HAND_SLICES[side]] = obs[OBS_EEF_HAND][HAND_DOF * k : HAND_DOF * (k + 1)]
        return action

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self._hz

    # -- the twin: the agent's own model, posed from the state it sends (the live viewer)

    def scene(self) -> RealBimanualEnv | None:
        """The twin the live viewer draws (this env, whose `model` and `data` are the agent's
        scene posed from the state it sends), or None when the agent's driver sends no model
        (hardware)."""
        return self if self._model_xml is not None else None

    @property
    def model_xml(self) -> str:
        """The MJCF the agent's driver sent (the sim driver's scene); an AttributeError when
        it sent none (hardware: `scene()` is None)."""
        if self._model_xml is None:
            raise AttributeError(f"robot agent {self.robot} ({self.driver}) sends no model")
        return self._model_xml

    @property
    def model(self) -> Any:
        return self._twin()[0]

    @property
    def data(self) -> Any:
        """The twin's `MjData`, posed (kinematics only) from the latest observation's state."""
        import mujoco

        from dexdash.sim.bimanual_env import STATE_SPEC

        model, data = self._twin()
        if self._twin_state is not self._state and self._state.size == mujoco.mj_stateSize(
            model, STATE_SPEC
        ):
            mujoco.mj_setState(model, data, self._state, STATE_SPEC)
            mujoco.mj_kinematics(model, data)
            self._twin_state = self._state
        return data

    def _twin(self) -> tuple[Any, Any]:
        import mujoco

        xml = self.model_xml
        if self._twin_model is None or self._twin_model[0] != xml:
            model = robot_visuals.model_from_xml(xml)
            self._twin_model = (xml, model, mujoco.MjData(model))
            self._twin_state = None
        _, model, data = self._twin_model
        return model, data

    def __repr__(self) -> str:
        return f"RealBimanualEnv(robot={self.robot!r}, task={self.task.name!r}, real=True)"
