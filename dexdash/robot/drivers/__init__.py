"""The drivers a robot agent can own: `sim` (the MuJoCo env as stand-in hardware) and
`deoxys_leap` (two Franka arms through Deoxys, two LEAP hands)."""

from __future__ import annotations

from typing import Any

from dexdash.errors import UnknownNameError
from dexdash.robot.drivers.base import Driver, DriverObservation

__all__ = ["DRIVERS", "Driver", "DriverObservation", "make_driver"]

DRIVERS = ("sim", "deoxys_leap")


def make_driver(name: str, **options: Any) -> Driver:
    """The driver `name` (one of `DRIVERS`) built with its options."""
    if name == "sim":
        from dexdash.robot.drivers.sim import SimDriver

        return SimDriver(**options)
    if name == "deoxys_leap":
        from dexdash.robot.drivers.deoxys_leap import DeoxysLeapDriver

        return DeoxysLeapDriver.from_options(**options)
    raise UnknownNameError("robot driver", name, DRIVERS)
