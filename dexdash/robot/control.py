"""What a robot agent does with its robot: the controller's session, the e-stop, each request.

`RobotControl` is the agent without the network: `open_session` checks a controller's hello
and prepares the driver, `handle(session, message)` answers one request (see
`dexdash.robot.protocol`), `estop` / `release` / `status` serve any connection. Every
driver call runs on one driver thread (`_DriverThread`), camera captures included; the wait
for the next control tick and the building of images and point clouds happen outside it,
so an e-stop from another connection holds the robot within one driver call.

An observation carries each key's capture time (`obs_times`, agent clock) and the time it
was sent (`sent_s`); it is stamped with its oldest capture, and camera frames already past
the deadline when it is sent are listed in `late_frames`: the action that answers it is
dropped as late (`dexdash.robot.timing`).
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexdash.contract import OBS_EEF_HAND, SIDES
from dexdash.errors import ActionError
from dexdash.robot.camera_obs import CameraRig, CapturePlan, ObsConfig, cloud_rng
from dexdash.robot.cameras import CameraFrame
from dexdash.robot.drivers.base import Driver, DriverObservation
from dexdash.robot.errors import CameraError, ProtocolError, RobotEStopped
from dexdash.robot.protocol import error_reply, require
from dexdash.robot.safety import HAND_SLICES, Clamps, SafetyFilter, SafetyLimits
from dexdash.robot.timing import DEFAULT_DEADLINE_PERIODS, DEFAULT_HZ, ActionDeadline, RateLimiter
from dexdash.sim import hand

DEFAULT_HEARTBEAT_TIMEOUT_S = 1.0


@dataclass(frozen=True)
class AgentSettings:
    """How an agent runs: its task, control rate, action deadline, heartbeat and limits."""

    task: str = "lift_box"
    hz: float = DEFAULT_HZ
    deadline_s: float | None = None  # None: DEFAULT_DEADLINE_PERIODS control periods
    heartbeat_timeout_s: float = DEFAULT_HEARTBEAT_TIMEOUT_S
    limits: SafetyLimits = field(default_factory=SafetyLimits)

    def __post_init__(self) -> None:
        for name in ("hz", "heartbeat_timeout_s", "deadline_s"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int | float) and value > 0):
                raise ValueError(f"{name} must be a number > 0; got {value!r}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.hz

    @property
    def action_deadline_s(self) -> float:
        return (
            DEFAULT_DEADLINE_PERIODS * self.period_s if self.deadline_s is None else self.deadline_s
        )


class _DriverThread:
    """Runs every driver call on one thread, one call at a time.

    Connections come and go on threads of their own, but an OpenGL context (the sim
    driver's renderers) and some hardware SDKs belong to the thread that made them. A
    function run here is atomic with respect to every other driver call.
    """

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="robot-driver")

    def __call__(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self._pool.submit(fn, *args).result()

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True)


class Refused(Exception):
    """A hello the agent turns down, with the protocol's error code."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(eq=False)
class Session:
    """What the agent knows about its controller connection."""

    peer: str
    hand_convention: str
    deadline: ActionDeadline
    safety: SafetyFilter
    command: np.ndarray
    cameras: CapturePlan
    cloud_rng: np.random.Generator = field(default_factory=lambda: cloud_rng(None))
    last_seq: int = -1


@dataclass(frozen=True, eq=False)
class _Reading:
    """What one observation is made of: the driver's reading and the camera frames."""

    driver: DriverObservation
    frames: dict[str, CameraFrame]


class RobotControl:
    """The robot's state between connections: driver, e-stop latch, rate, controller."""

    def __init__(
        self,
        driver: Driver,
        settings: AgentSettings,
        *,
        cameras: CameraRig | None = None,
        log: Callable[[str], None],
    ) -> None:
        self.driver = driver
        self.settings = settings
        self.cameras = CameraRig() if cameras is None else cameras
        self._log = log
        self._on_driver = _DriverThread()
        self._rate = RateLimiter(settings.period_s)
        self._estopped = threading.Event()
        self._estop_reason: str | None = None
        self.session: Session | None = None  # set and cleared by the agent
        self._steps = self._episodes = 0

    @property
    def estopped(self) -> bool:
        return self._estopped.is_set()

    def close(self) -> None:
        """Hold the robot, close the driver and the cameras, and stop the driver thread."""

        def hold_and_close() -> None:
            try:
                self.driver.hold()
            finally:
                try:
                    self.driver.close()
                finally:
                    self.cameras.close()

        try:
            self._on_driver(hold_and_close)
        finally:
            self._on_driver.shutdown()

    # -- the e-stop and the status, from any connection

    def estop(self, reason: str = "") -> None:
        """Latch the e-stop and hold the robot's measured pose."""
        self._estop_reason = reason or "e-stop"
        self._estopped.set()
        self._on_driver(self._hold)
        self._log(f"E-STOP latched ({self._estop_reason}); holding position")

    def release(self) -> bool:
        """Release a latched e-stop; returns whether one was latched."""
        was = self._estopped.is_set()

        def release() -> None:
            self._estopped.clear()
            self._estop_reason = None
            self._hold()
            self._rate.restart()

        self._on_driver(release)
        if was:
            self._log("e-stop released")
        return was

    def status(self) -> dict[str, Any]:
        session = self.session
        return {
            "type": "status",
            "driver": self.driver.name,
            "task": self.settings.task,
            "hz": self.settings.hz,
            "deadline_s": self.settings.action_deadline_s,
            "estopped": self._estopped.is_set(),
            "estop_reason": self._estop_reason,
            "controller": None if session is None else session.peer,
            "steps": self._steps,
            "episodes": self._episodes,
        }

    def _hold(self) -> np.ndarray:
        """On the driver thread: hold, and make the hold the session's command."""
        command = self.driver.hold()
        session = self.session
        if session is not None:
            session.command = command
            session.safety.reset(command)
        return command

    # -- the controller's session

    def open_session(self, peer: str, hello: dict[str, Any]) -> tuple[Session, tuple[str, ...]]:
        """A controller's session from its hello (task, hand convention, observation), with
        the driver configured and holding; also the observation keys it will get."""
        task = require(hello, "task", str)
        if task != self.settings.task:
            raise Refused(
                "task_mismatch",
                f"the env asks for task {task!r}; this agent runs task {self.settings.task!r}",
            )
        convention = hand.check_convention(require(hello, "hand_convention", str))
        plan = self.cameras.plan(ObsConfig.from_hello(hello))
        obs_keys = (*self._on_driver(lambda: self.driver.obs_keys), *plan.keys)
        command = self._on_driver(self.driver.hold)
        safety = SafetyFilter(self.settings.limits, period_s=self.settings.period_s)
        safety.reset(command)
        session = Session(
            peer=peer,
            hand_convention=convention,
            deadline=ActionDeadline(self.settings.action_deadline_s),
            safety=safety,
            command=command,
            cameras=plan,
        )
        return session, obs_keys

    def end_session(self, session: Session, why: str) -> None:
        """The controller is gone (`why`): hold, and free the robot for the next one."""
        try:
            self._on_driver(self.driver.hold)
        except Exception as exc:  # the session ends all the same; the failure is told
            self._log(f"could not hold after the controller left: {type(exc).__name__}: {exc}")
        finally:
            self.session = None
        self._log(f"controller {session.peer}: {why}; holding position")

    def handle(self, session: Session | None, message: dict[str, Any]) -> dict[str, Any]:
        """The reply to one request; failures become `error` replies with their code."""
        rid = message.get("id")
        try:
            reply = getattr(self, f"_on_{message['type']}")(session, message)
        except (ProtocolError, ActionError, CameraError) as exc:
            return error_reply(rid, "bad_request", str(exc))
        except RobotEStopped as exc:
            return error_reply(rid, "estopped", str(exc))
        except Exception as exc:  # the driver's failure goes to the client, and is logged here
            self._log(f"driver failure:\n{traceback.format_exc().rstrip()}")
            return error_reply(rid, "driver", f"{type(exc).__name__}: {exc}")
        reply["id"] = rid
        return reply

    # -- requests

    def _read(self, session: Session) -> _Reading:
        """On the driver thread: a driver reading, then the session's camera frames."""
        return _Reading(self.driver.observe(), self.cameras.capture(session.cameras))

    def _obs_reply(self, session: Session, reading: _Reading, **extra: Any) -> dict[str, Any]:
        values = dict(reading.driver.values)
        if OBS_EEF_HAND in values:
            values[OBS_EEF_HAND] = hand.from_sim(values[OBS_EEF_HAND], session.hand_convention)
        times = dict.fromkeys(values, reading.driver.captured_s)
        frames, frame_times = self.cameras.arrays(
            session.cameras, reading.frames, session.cloud_rng
        )
        values.update(frames)
        times.update(frame_times)
        sent_s = time.monotonic()
        late_frames = session.deadline.late_keys(frame_times, sent_s)
        obs_id = session.deadline.stamp(min(times.values()), late_frame=bool(late_frames))
        return {
            "type": "obs",
            "obs_id": obs_id,
            "obs": values,
            "state": reading.driver.state,
            "obs_times": times,
            "sent_s": sent_s,
            "late_frames": list(late_frames),
            **extra,
        }

    def _refuse_if_estopped(self) -> None:
        if self._estopped.is_set():
            raise RobotEStopped(
                f"e-stop latched ({self._estop_reason}): the robot holds and refuses steps until "
                "it is released (dexdash.robot.release or the next episode's reset)"
            )

    def _on_reset(self, session: Session, message: dict[str, Any]) -> dict[str, Any]:
        seed = message.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ProtocolError(f"'reset' field 'seed' must be an int or None; got {seed!r}")

        def reset() -> tuple[bool, _Reading]:
            released = self._estopped.is_set()
            self._estopped.clear()
            self._estop_reason = None
            self.driver.reset(seed)
            self._hold()
            session.last_seq = -1
            session.cloud_rng = cloud_rng(seed)
            self._rate.restart()
            return released, self._read(session)

        released, reading = self._on_driver(reset)
        self._episodes += 1
        if released:
            self._log("e-stop released by the reset of the next episode")
        return self._obs_reply(session, reading, released_estop=released)

    def _on_observe(self, session: Session, message: dict[str, Any]) -> dict[str, Any]:
        return self._obs_reply(session, self._on_driver(self._read, session))

    def _on_step(self, session: Session, message: dict[str, Any]) -> dict[str, Any]:
        from dexdash.sim.bimanual_env import check_action

        arrival = time.monotonic()
        seq = require(message, "seq", int)
        obs_id = require(message, "obs_id", int)
        action = check_action(require(message, "action", np.ndarray))
        if seq <= session.last_seq:
            raise ProtocolError(f"step seq {seq} does not follow {session.last_seq}")
        self._refuse_if_estopped()
        verdict = session.deadline.judge(obs_id, arrival)

        def apply() -> Clamps | None:
            self._refuse_if_estopped()  # an e-stop may have come while this call waited
            if verdict.dropped:
                command, clamps = session.command, None
            else:
                converted = action.copy()
                for side in SIDES:
                    sl = HAND_SLICES[side]
                    converted[sl] = hand.to_sim(action[sl], session.hand_convention)
                command, clamps = session.safety.apply(converted)
            self.driver.apply(command)
            session.command = command
            return clamps

        clamps = self._on_driver(apply)
        session.last_seq = seq
        self._steps += 1
        self._rate.wait()
        reading = self._on_driver(self._read, session)
        step = {
            "seq": seq,
            "dropped": verdict.dropped,
            "age_s": verdict.age_s,
            "late_frame": verdict.late_frame,
            "sent_at": message.get("sent_at"),
            "clamped": {"workspace": 0, "speed": 0, "hand": 0}
            if clamps is None
            else clamps.to_json(),
        }
        return self._obs_reply(session, reading, step=step)

    def _on_reset_to(self, session: Session, message: dict[str, Any]) -> dict[str, Any]:
        state = require(message, "state", np.ndarray)

        def reset_to() -> _Reading:
            self.driver.reset_to(np.asarray(state, dtype=np.float64))
            self._hold()
            return self._read(session)

        return self._obs_reply(session, self._on_driver(reset_to))

    def _on_render(self, session: Session, message: dict[str, Any]) -> dict[str, Any]:
        camera = require(message, "camera", str)
        height, width = require(message, "height", int), require(message, "width", int)
        image = self._on_driver(self.cameras.render, camera, height, width)
        return {"type": "image", "image": image}

    def _on_estop(self, session: Session | None, message: dict[str, Any]) -> dict[str, Any]:
        reason = message.get("reason")
        self.estop(reason if isinstance(reason, str) else "")
        return self.status()

    def _on_release(self, session: Session | None, message: dict[str, Any]) -> dict[str, Any]:
        self.release()
        return self.status()

    def _on_status(self, session: Session | None, message: dict[str, Any]) -> dict[str, Any]:
        return self.status()

    def _on_bye(self, session: Session, message: dict[str, Any]) -> dict[str, Any]:
        return self.status()
