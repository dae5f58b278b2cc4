"""`TableObject`: a task object of one primitive geom that stands on the table on a free
joint (the box, the can, the ball, the sponge, a packaging item): its shape, mass, contact
and colour, its height at rest, and the body it adds to a spec."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

import mujoco

from dexdash.sim.tasks.base import add_free_body
from dexdash.sim.workcell import TABLE_TOP_Z_M, world_geom_kw

__all__ = ["TableObject"]

_T = TypeVar("_T", bound="TableObject")


@dataclass(frozen=True, kw_only=True)
class TableObject:
    """A primitive geom of MuJoCo type `geom` and `size` (MuJoCo's half sizes) whose centre
    is `half_height_m` above the table top when it stands on it. `friction` is MuJoCo's
    (sliding, torsional, rolling); every task object collides with the hands and the table.
    """

    geom: mujoco.mjtGeom
    size: tuple[float, float, float]
    half_height_m: float
    mass_kg: float
    rgba: tuple[float, float, float, float]
    friction: tuple[float, float, float] = (1.5, 0.02, 0.002)
    condim: int = 4

    @classmethod
    def box(cls: type[_T], half_size_m: tuple[float, float, float], **kwargs: Any) -> _T:
        """A box of half sizes `half_size_m` (x, y, z), standing on its z face."""
        size, half_height = half_size_m, half_size_m[2]
        return cls(geom=mujoco.mjtGeom.mjGEOM_BOX, size=size, half_height_m=half_height, **kwargs)

    @classmethod
    def cylinder(cls: type[_T], radius_m: float, half_height_m: float, **kwargs: Any) -> _T:
        """An upright cylinder (a can)."""
        size = (radius_m, half_height_m, 0)
        return cls(
            geom=mujoco.mjtGeom.mjGEOM_CYLINDER, size=size, half_height_m=half_height_m, **kwargs
        )

    @classmethod
    def sphere(cls: type[_T], radius_m: float, **kwargs: Any) -> _T:
        """A ball."""
        size = (radius_m, 0, 0)
        return cls(geom=mujoco.mjtGeom.mjGEOM_SPHERE, size=size, half_height_m=radius_m, **kwargs)

    @property
    def radius_m(self) -> float:
        """A cylinder's, sphere's or capsule's radius (MuJoCo's first size)."""
        return self.size[0]

    @property
    def rest_z_m(self) -> float:
        """The height of its centre (world, metres) while it stands on the table."""
        return TABLE_TOP_Z_M + self.half_height_m

    def geom_kw(self) -> dict[str, Any]:
        """Its geom's `MjsBody.add_geom` keyword arguments."""
        return {
            "type": self.geom,
            "size": list(self.size),
            "mass": self.mass_kg,
            "friction": list(self.friction),
            "condim": self.condim,
            **world_geom_kw(list(self.rgba)),
        }

    def add(
        self, spec: mujoco.MjSpec, name: str, *, xy: tuple[float, float], **geom: Any
    ) -> mujoco.MjsBody:
        """Add it to the spec as body `name` standing at `xy` on the table, on its free joint
        (`add_free_body`'s names); `geom` adds to or overrides its geom's attributes."""
        return add_free_body(spec, name, pos=[*xy, self.rest_z_m], **{**self.geom_kw(), **geom})
