"""Two Franka arms through Deoxys and two LEAP hands: the hardware behind a robot agent.

This module is the only one that imports the hardware packages, lazily, when the driver is
built. It is kept thin: every conversion (hand convention, frames, OSC deltas, IK) is in
`dexdash.robot.hardware`, every limit in `dexdash.robot.safety`, all timing in the agent.
It cannot run without the hardware, so it is not exercised by the tests.

The calls it makes, as the public sources define them (deoxys_control:
`deoxys/franka_interface/franka_interface.py`, `deoxys/utils/config_utils.py`,
`deoxys/experimental/motion_utils.py`, franka-interface `osc_impedance.cpp`; LEAP_Hand_API:
`python/main.py`, `python/leap_hand_utils/dynamixel_client.py`):

- `deoxys.franka_interface.FrankaInterface(general_cfg_file, control_freq=...,
  has_gripper=False, use_visualizer=False)`; `.control(controller_type=, action=,
  controller_cfg=)`; `.last_q`, `.last_eef_pose` (4x4 O_T_EE), `.state_buffer_size`.
- `deoxys.utils.config_utils.get_default_controller_config(type)`,
  `deoxys.utils.YamlConfig(path).as_easydict()`,
  `deoxys.experimental.motion_utils.reset_joints_to(interface, joints)`.
- `leap_hand_utils.dynamixel_client.DynamixelClient(motor_ids, port, baudrate)`: `connect`,
  `sync_write(ids, values, address, size)`, `set_torque_enabled`, `write_desired_pos`,
  `read_pos`, `disconnect`. LEAP_Hand_API's `LeapNode` hard-codes its serial port, so the
  hand setup below repeats `LeapNode.__init__` (position-current mode, gains, current
  limit) with one port per hand.

Both come from their GitHub repositories (UT-Austin-RPL/deoxys_control's `deoxys/`
folder installed with pip, LEAP_Hand_API's `python/` folder on the path), not from PyPI,
whose `deoxys` is an unrelated project.

Assumptions to check on the robot: Desk's end effector is the bare flange (F_T_EE
identity; checked against the model at start, see `MAX_EE_FRAME_ERROR_M`), the arm bases
and hand mounts sit where the simulator's model puts them (`BimanualKinematics`), and the
LEAP hands' motor ids are 0..15 in hardware order. Its readings carry the robot keys only
(no object pose); images and point clouds come from the agent's camera sources
(`--camera_source realsense`).
"""

from __future__ import annotations

import importlib
import json
import threading
import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from dexdash.contract import (
    ACTION_DIM,
    HAND_DOF,
    OBS_EEF_HAND,
    OBS_EEF_POS,
    OBS_EEF_QUAT,
    PANDA_HOME_QPOS,
    SIDES,
)
from dexdash.robot.drivers.base import DriverObservation
from dexdash.robot.errors import DriverUnavailable, RobotDriverError
from dexdash.robot.hardware import (
    NO_GRIPPER,
    BimanualKinematics,
    leap_reading_to_sim,
    leap_targets,
    osc_delta_action,
)
from dexdash.robot.safety import HAND_SLICES, POS_SLICES, QUAT_SLICES

CONTROLLERS = {"osc": "OSC_POSE", "joint_impedance": "JOINT_IMPEDANCE"}
# FrankaInterface.control sleeps to keep its own control_freq; the agent keeps the rate, so
# the interface's own throttle is set far above it (two arms are commanded one after the
# other within one period).
_UNTHROTTLED_HZ = 1000.0
MAX_EE_FRAME_ERROR_M = 0.01
_STATE_WAIT_S = 5.0
# LeapNode's defaults (LEAP_Hand_API python/main.py): Dynamixel control table addresses.
_ADDR_OPERATING_MODE, _ADDR_KP, _ADDR_KI, _ADDR_KD, _ADDR_CURRENT_LIMIT = 11, 84, 82, 80, 102
_POSITION_CURRENT_MODE = 5
_SIDE_JOINTS = [0, 4, 8]  # the MCP side joints get 3/4 of the gains, as in LeapNode


def _require(module: str, package: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise DriverUnavailable(
            f"the deoxys_leap driver needs {package} (import {module!r} failed: {exc}); install "
            "it on the robot's computer from its repository (the PyPI package named 'deoxys' is "
            "another project), or run `dexdash robot-agent --driver sim` to use the simulator "
            "as the robot"
        ) from None


@dataclass(frozen=True)
class DeoxysLeapConfig:
    """The robot's wiring: Deoxys configs per arm, controller, LEAP serial ports, gains."""

    interface_cfg: dict[str, str] = field(
        default_factory=lambda: {"right": "charmander.yml", "left": "bulbasaur.yml"}
    )
    controller: str = "osc"
    controller_cfg: dict[str, str | None] = field(default_factory=lambda: {s: None for s in SIDES})
    leap_port: dict[str, str] = field(
        default_factory=lambda: {"right": "/dev/ttyUSB0", "left": "/dev/ttyUSB1"}
    )
    leap_baudrate: int = 4_000_000
    leap_kp: float = 600.0
    leap_ki: float = 0.0
    leap_kd: float = 200.0
    leap_current_limit: float = 350.0
    home_qpos: tuple[float, ...] = tuple(PANDA_HOME_QPOS)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(
                f"unknown controller {self.controller!r}; valid: {', '.join(CONTROLLERS)}"
            )
        for name in ("interface_cfg", "controller_cfg", "leap_port"):
            if sorted(getattr(self, name)) != sorted(SIDES):
                raise ValueError(f"{name} needs one entry per arm: {', '.join(SIDES)}")

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> DeoxysLeapConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown deoxys_leap config keys {unknown}; valid: {sorted(known)}")
        values = dict(data)
        if "home_qpos" in values:
            values["home_qpos"] = tuple(float(v) for v in values["home_qpos"])
        return cls(**values)


class _LeapHand:
    """One LEAP hand on its own serial port, set up as LEAP_Hand_API's LeapNode does."""

    def __init__(self, dynamixel: Any, config: DeoxysLeapConfig, port: str) -> None:
        self.motors = list(range(HAND_DOF))
        self.client = dynamixel.DynamixelClient(self.motors, port, config.leap_baudrate)
        self.client.connect()
        ones = np.ones(HAND_DOF)
        self.client.sync_write(self.motors, ones * _POSITION_CURRENT_MODE, _ADDR_OPERATING_MODE, 1)
        self.client.set_torque_enabled(self.motors, True)
        for address, gain in ((_ADDR_KP, config.leap_kp), (_ADDR_KD, config.leap_kd)):
            self.client.sync_write(self.motors, ones * gain, address, 2)
            self.client.sync_write(_SIDE_JOINTS, np.ones(3) * gain * 0.75, address, 2)
        self.client.sync_write(self.motors, ones * config.leap_ki, _ADDR_KI, 2)
        self.client.sync_write(
            self.motors, ones * config.leap_current_limit, _ADDR_CURRENT_LIMIT, 2
        )

    def command(self, q_sim: np.ndarray) -> None:
        self.client.write_desired_pos(self.motors, leap_targets(q_sim))

    def read(self) -> np.ndarray:
        return leap_reading_to_sim(np.asarray(self.client.read_pos(), dtype=np.float64))


class DeoxysLeapDriver:
    """Commands both arms (OSC pose or joint impedance with IK) and both hands."""

    name = "deoxys_leap"
    model_xml = None

    @classmethod
    def from_options(
        cls, task: str = "", driver_config: str | None = None, **unused: Any
    ) -> DeoxysLeapDriver:
        """Built from `dexdash robot-agent --driver_config FILE` (JSON of DeoxysLeapConfig)."""
        bad = sorted(k for k, v in unused.items() if v)
        if bad:
            raise ValueError(
                f"the deoxys_leap driver takes no {', '.join(bad)} (sim driver options)"
            )
        data = {}
        if driver_config is not None:
            with open(driver_config) as f:
                data = json.load(f)
        return cls(DeoxysLeapConfig.from_json(data))

    def __init__(self, config: DeoxysLeapConfig) -> None:
        franka = _require("deoxys.franka_interface", "Deoxys (deoxys_control)")
        deoxys = _require("deoxys", "Deoxys (deoxys_control)")
        utils = _require("deoxys.utils", "Deoxys (deoxys_control)")
        config_utils = _require("deoxys.utils.config_utils", "Deoxys (deoxys_control)")
        self._motion = _require("deoxys.experimental.motion_utils", "Deoxys (deoxys_control)")
        dynamixel = _require("leap_hand_utils.dynamixel_client", "LEAP_Hand_API's python/ folder")
        self.config = config
        self._type = CONTROLLERS[config.controller]
        self.kinematics = BimanualKinematics()
        self._arms = {
            side: franka.FrankaInterface(
                f"{deoxys.config_root}/{config.interface_cfg[side]}",
                control_freq=_UNTHROTTLED_HZ,
                has_gripper=False,
                use_visualizer=False,
            )
            for side in SIDES
        }
        self._cfg = {
            side: (
                config_utils.get_default_controller_config(self._type)
                if config.controller_cfg[side] is None
                else utils.YamlConfig(config.controller_cfg[side]).as_easydict()
            )
            for side in SIDES
        }
        self._hands = {side: _LeapHand(dynamixel, config, config.leap_port[side]) for side in SIDES}
        self._check_ee_frames()

    # -- readings

    def _q(self, side: str) -> np.ndarray:
        arm = self._arms[side]
        deadline = time.monotonic() + _STATE_WAIT_S
        while arm.state_buffer_size == 0:
            if time.monotonic() > deadline:
                raise RobotDriverError(
                    f"no state from the {side} arm's franka-interface in {_STATE_WAIT_S} s; is "
                    f"it running and is {self.config.interface_cfg[side]} its config?"
                )
            time.sleep(0.01)
        return np.asarray(arm.last_q, dtype=np.float64)

    def _check_ee_frames(self) -> None:
        for side in SIDES:
            model = self.kinematics.base_T_flange(side, self._q(side))
            error = float(np.linalg.norm(model[:3, 3] - self._arms[side].last_eef_pose[:3, 3]))
            if error > MAX_EE_FRAME_ERROR_M:
                raise RobotDriverError(
                    f"the {side} arm's O_T_EE is {error:.3f} m from the flange pose of the model; "
                    "set the end effector to none in Desk (F_T_EE identity) and check the arm"
                )

    obs_keys = (OBS_EEF_POS, OBS_EEF_QUAT, OBS_EEF_HAND)

    def observe(self) -> DriverObservation:
        captured = time.monotonic()
        pos, quat, hands, joints = [], [], [], []
        for side in SIDES:
            q = self._q(side)
            p, r = self.kinematics.palm_pose(side, q)
            pos.append(p)
            quat.append(r)
            joints.append(q)
            hands.append(self._hands[side].read())
        values = {
            OBS_EEF_POS: np.concatenate(pos),
            OBS_EEF_QUAT: np.concatenate(quat),
            OBS_EEF_HAND: np.concatenate(hands),
        }
        return DriverObservation(
            values=values, state=np.concatenate(joints + hands), captured_s=captured
        )

    # -- commands

    def apply(self, command: np.ndarray) -> None:
        for side in SIDES:
            arm, cfg = self._arms[side], self._cfg[side]
            pos, quat = command[POS_SLICES[side]], command[QUAT_SLICES[side]]
            if self._type == "OSC_POSE":
                action = osc_delta_action(
                    arm.last_eef_pose,
                    self.kinematics.flange_goal(side, pos, quat),
                    translation_scale=float(cfg.action_scale.translation),
                    rotation_scale=float(cfg.action_scale.rotation),
                )
            else:
                q = self.kinematics.joint_targets(side, self._q(side), pos, quat)
                action = np.concatenate([q, [NO_GRIPPER]])
            arm.control(controller_type=self._type, action=action, controller_cfg=cfg)
            self._hands[side].command(command[HAND_SLICES[side]])

    def hold(self) -> np.ndarray:
        values = self.observe().values
        command = np.empty(ACTION_DIM)
        for k, side in enumerate(SIDES):
            command[POS_SLICES[side]] = values[OBS_EEF_POS][3 * k : 3 * k + 3]
            command[QUAT_SLICES[side]] = values[OBS_EEF_QUAT][4 * k : 4 * k + 4]
            command[HAND_SLICES[side]] = values[OBS_EEF_HAND][HAND_DOF * k : HAND_DOF * (k + 1)]
        self.apply(command)
        return command

    def reset(self, seed: int | None) -> None:
        home = list(self.config.home_qpos)
        # Both arms go home at once: reset_joints_to blocks until one arm arrives.
        threads = [
            threading.Thread(target=self._motion.reset_joints_to, args=(self._arms[s], home))
            for s in SIDES
        ]
        for t in threads:
            t.start()
        for side in SIDES:
            self._hands[side].command(np.zeros(HAND_DOF))
        for t in threads:
            t.join()

    def reset_to(self, state: np.ndarray) -> None:
        raise RobotDriverError("a real robot cannot be set to a recorded state (reset_to)")

    def close(self) -> None:
        for side in SIDES:
            self._hands[side].client.disconnect()
            self._arms[side].close()
