"""What can go wrong between dexdash and a robot agent, as domain errors."""

from __future__ import annotations

from dexdash.errors import DexdashError


class RobotError(DexdashError):
    """Base of the robot bridge's errors."""


class RobotConnectionError(RobotError, ConnectionError):
    """The agent cannot be reached, or the connection (or its heartbeat) was lost.

    The agent holds the robot's position when it loses its controller; an episode that sees
    this error ends as a rollout exception and the next `reset()` reconnects.
    """


class RobotBusyError(RobotConnectionError):
    """Another controller holds the robot (one controller at a time)."""


class RobotEStopped(RobotError):
    """The agent's e-stop is latched: the robot holds and steps are refused until a release
    (`dexdash.robot.release`) or the next episode's reset."""


class RobotDriverError(RobotError):
    """The agent's driver failed (hardware fault, the stand-in's physics diverged)."""


class ProtocolError(RobotError, ValueError):
    """A message that breaks the wire protocol: bad framing, field, type or version."""


class DriverUnavailable(RobotError, ImportError):
    """A driver or camera source whose packages are not installed (the hardware driver, a
    RealSense, on a dev machine)."""


class CameraError(RobotError, ValueError):
    """A camera the agent cannot provide (it names the ones it has), or one that fails."""
