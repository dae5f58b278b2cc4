"""`sponge_pick`: the right hand picks a kitchen sponge off the table."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

from dexdash.contract import OBS_OBJECT_POS, OBS_OBJECT_QUAT
from dexdash.sim.rotations import yaw_of
from dexdash.sim.tasks.base import LiftTask, TableRegion
from dexdash.sim.tasks.objects import TableObject
from dexdash.sim.tasks.phases import (
    OPEN_HAND,
    Phase,
    PhaseExpert,
    Pose,
    curled_hand,
    palm_down_quat,
)

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv

SPONGE_RGBA = (0.96, 0.82, 0.25, 1.0)
SCRUB_RGBA = (0.18, 0.55, 0.3, 1.0)


@dataclass
class SpongePick(LiftTask):
    """The right hand lifts a sponge: success once its centre is 10 cm above its rest height.

    The sponge is one box (yellow foam, a green scrub layer drawn on top); its contacts are
    a little soft (`solref`), so fingers sink in a few millimetres as into foam.
    """

    body_name: ClassVar[str] = "sponge"
    name: ClassVar[str] = "sponge_pick"
    description: ClassVar[str] = "The right hand picks a soft sponge off the table and lifts it."
    default_horizon: ClassVar[int] = 200
    sponge: TableObject = TableObject.box((0.05, 0.032, 0.022), mass_kg=0.04, rgba=SPONGE_RGBA)
    scrub_half_thickness_m: float = 0.003
    # Contact time constant and damping ratio: twice MuJoCo's default 0.02 s, softer.
    solref: tuple[float, float] = (0.04, 1.0)
    lift_height_m: float = 0.10
    # The sponge's yaw is its long side's angle from the world x; a box looks the same
    # turned by pi, so its range covers 1.8 of the pi that tell poses apart.
    region: TableRegion = TableRegion((0.46, 0.58), (-0.2, -0.06), (-0.33, 1.47))

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        body = self.sponge.add(spec, "sponge", xy=(0.5, -0.12), solref=list(self.solref))
        hx, hy, hz = self.sponge.size
        t = self.scrub_half_thickness_m
        # The scrub layer: drawn only (no contacts, no mass), just proud of the top face.
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, hz - t + 0.0005],
            size=[hx + 0.0005, hy + 0.0005, t],
            rgba=list(SCRUB_RGBA),
            contype=0,
            conaffinity=0,
            mass=0,
        )

    @property
    def lifted(self) -> TableObject:
        return self.sponge

    def expert(self, env: BimanualEnv) -> SpongePickExpert:
        return SpongePickExpert(env, self)


class SpongePickExpert(PhaseExpert[SpongePick]):
    """The right hand comes down over the sponge, palm down with the fingers across its
    short side, pinches it between the curled fingers and the thumb and lifts it."""

    # The fingers point this way (yaw about the world z, radians), give or take pi/2: out
    # to the right and forwards, where the right arm reaches with the palm down.
    fingers_yaw_rad = -1.0
    # Finger curl (MCP, PIP, DIP) and thumb joints 12-15 of the grip, radians: a little
    # more than `CAGE_GRIP`, to pinch the thin sponge.
    grip = curled_hand(1.1, 1.3, 1.2, (1.8, 0.0, 0.8, 0.8))
    # The palm site on the sponge's top face, this far back from its centre along the
    # fingers: the curled fingers then hook under its far edge.
    palm_back_m = 0.03
    lift_m = 0.16

    def plan(self) -> list[Phase]:
        obs = self.task.object_obs(self.env.data)
        centre = obs[OBS_OBJECT_POS]
        # The fingers point across the sponge (along its local y), the way nearer the
        # preferred one.
        across = yaw_of(obs[OBS_OBJECT_QUAT]) + np.pi / 2 - self.fingers_yaw_rad
        across = self.fingers_yaw_rad + (across + np.pi / 2) % np.pi - np.pi / 2
        fingers = np.array([np.cos(across), np.sin(across), 0.0])
        right_q = palm_down_quat(across)
        left = self.held_poses()[1]

        def right_at(point: np.ndarray) -> Callable[[], tuple[Pose, Pose]]:
            return lambda: (Pose(point, right_q), left)

        z = np.array([0.0, 0.0, 1.0])
        top = centre + z * self.task.sponge.half_height_m
        grasp = top - fingers * self.palm_back_m
        grip = self.grip
        return [
            Phase(30, right_at(grasp + z * 0.10), OPEN_HAND, OPEN_HAND),
            Phase(20, right_at(grasp), OPEN_HAND, OPEN_HAND),
            Phase(15, right_at(grasp), grip, OPEN_HAND),
            Phase(40, right_at(grasp + z * self.lift_m), grip, OPEN_HAND),
            Phase(1000, right_at(grasp + z * self.lift_m), grip, OPEN_HAND),
        ]
