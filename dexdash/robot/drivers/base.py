"""What the agent asks of a driver: the hardware (or its stand-in) behind one robot agent.

A driver speaks the `radians` hand convention (`q_sim`, LEAP hardware order) and the
46-dim layout; the agent converts the client's convention and applies the safety limits
before a command reaches it. Every call comes from the agent's one driver thread. A driver
reads the robot (and the stand-in's objects); cameras are the agent's camera sources
(`dexdash.robot.cameras`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True, eq=False)
class DriverObservation:
    """One reading: observation arrays (robot0_eef_hand in radians), the state vector the
    rollout records, and when it was captured (the agent's `time.monotonic()`)."""

    values: dict[str, np.ndarray]
    state: np.ndarray
    captured_s: float


class Driver(Protocol):
    """The hardware behind an agent."""

    name: str

    @property
    def model_xml(self) -> str | None:
        """The MJCF of the robot's stand-in model, if any (written as HDF5 `model_file`)."""
        ...

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """The keys of its readings (the robot's, and the stand-in's object pose)."""
        ...

    def reset(self, seed: int | None) -> None:
        """Bring the robot to its start pose (the stand-in samples its scene from `seed`)."""
        ...

    def apply(self, command: np.ndarray) -> None:
        """Command one control period: palm poses (world frame) and hand joints (radians)."""
        ...

    def hold(self) -> np.ndarray:
        """Command the measured pose now; returns that command (the one in force)."""
        ...

    def observe(self) -> DriverObservation:
        """A fresh reading."""
        ...

    def reset_to(self, state: np.ndarray) -> None:
        """Restore a recorded state (only a simulated stand-in can)."""
        ...

    def close(self) -> None: ...
