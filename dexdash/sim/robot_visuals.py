"""The robot's looks: Menagerie's Panda and LEAP hand meshes on the links of `dexdash.sim.robot`.

With `robot_visual="meshes"` (the default) every link also carries the visual meshes shipped
in `dexdash/sim/assets/robot/` (made offline by `tools/make_robot_meshes.py`; the folder's
NOTICE.md says from what and how, beside the licenses), and the link's primitive geoms move
to the collision group, which cameras and the viewer do not draw. With "primitive" the
primitives are drawn, as they are built. The physics is the same either way: the meshes
are massless and touch nothing, and the primitives keep their masses and contacts.

The mesh files reach MuJoCo as in-memory assets under their bare names, so a model's MJCF
names no path on this machine; `model_from_xml` compiles such an MJCF again anywhere.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import mujoco

from dexdash.contract import ROBOT_VISUALS
from dexdash.errors import UnknownNameError
from dexdash.sim import robot

ASSET_DIR = Path(__file__).parent / "assets" / "robot"
# MuJoCo's renderer and the viewer draw geom groups 0-2 and hide 3-5 (Menagerie's convention:
# visuals in 2, collisions in 3).
VISUAL_GROUP = 2
COLLISION_GROUP = 3


@dataclass(frozen=True)
class Shade:
    """A material of the meshes."""

    name: str
    rgba: tuple[float, float, float, float]
    specular: float = 0.5
    shininess: float = 0.25


# The Panda's white and dark grey, the LEAP's black; the fingertip pads in the side's colour
# of the primitive look, so that a frame tells the two hands apart.
SHADES = (
    Shade("panda_light", (0.92, 0.93, 0.94, 1.0)),
    Shade("panda_dark", (0.25, 0.25, 0.27, 1.0)),
    Shade("leap_black", (0.2, 0.2, 0.2, 1.0), specular=0.3),
    Shade("leap_pad_right", robot.RIGHT_RGBA, specular=0.2),
    Shade("leap_pad_left", robot.LEFT_RGBA, specular=0.2),
)

# The wrist adapter between the Panda's flange and the LEAP palm (a plain disc: the meshes
# have none), as wide as the flange.
ADAPTER_RADIUS_M = 0.035
# Links with dark parts besides the white shell (links 1 and 2 are white only).
_PANDA_DARK_LINKS = (0, 3, 4, 5, 6, 7)
# Drawn, massless, touching nothing.
_VISUAL_GEOM = {"group": VISUAL_GROUP, "contype": 0, "conaffinity": 0, "mass": 0.0}
_FINGER_MESHES = {"mcp": "leap_base", "pip": "leap_proximal", "dip": "leap_medial"}
_THUMB_MESHES = {"th_pip": "leap_thumb_base", "th_dip": "leap_thumb_proximal"}


def check_robot_visual(robot_visual: str) -> str:
    if robot_visual not in ROBOT_VISUALS:
        raise UnknownNameError("robot visual", robot_visual, ROBOT_VISUALS)
    return robot_visual


def panda_meshes() -> dict[str, tuple[tuple[str, str], ...]]:
    """Per arm body (`link0` .. `link7`), its (mesh, shade) pairs."""
    return {
        f"link{i}": (
            (f"panda_link{i}_light", "panda_light"),
            *((f"panda_link{i}_dark", "panda_dark"),) * (i in _PANDA_DARK_LINKS),
        )
        for i in range(len(robot.PANDA_LINKS))
    }


def hand_meshes(side: str) -> dict[str, tuple[tuple[str, str], ...]]:
    """Per hand body (`palm_body`, `if_mcp`, ..., `th_tip`), its (mesh, shade) pairs. The
    finger parts are one set of files for both hands; the palm and the thumb's first link
    are each side's own (the left palm is the right one mirrored)."""
    pad = f"leap_pad_{side}"
    meshes: dict[str, tuple[tuple[str, str], ...]] = {
        "palm_body": ((f"leap_{side}_palm_body", "leap_black"),),
        "th_base": ((f"leap_{side}_th_base", "leap_black"),),
        **{body: ((mesh, "leap_black"),) for body, mesh in _THUMB_MESHES.items()},
        "th_tip": (("leap_thumb_distal", "leap_black"), ("leap_thumb_tip", pad)),
    }
    for finger in ("if", "mf", "rf"):
        for link, mesh in _FINGER_MESHES.items():
            meshes[f"{finger}_{link}"] = ((mesh, "leap_black"),)
        meshes[f"{finger}_tip"] = (("leap_distal", "leap_black"), ("leap_tip", pad))
    return meshes


def mesh_assets() -> dict[str, bytes]:
    """The shipped mesh files by bare name, as `MjSpec.assets` and `from_xml_string` take."""
    return dict(_mesh_files())


@functools.cache
def _mesh_files() -> tuple[tuple[str, bytes], ...]:
    # Read once per process: every env build (each worker's, each evaluation's) takes them.
    return tuple((path.name, path.read_bytes()) for path in sorted(ASSET_DIR.glob("*.obj")))


def add_robot_meshes(spec: mujoco.MjSpec, sides: tuple[str, ...]) -> None:
    """Dress the arms and hands of `sides`, built by `robot.add_bimanual_robot`, in meshes;
    their primitive geoms go to the collision group."""
    for geom in spec.geoms:
        if (geom.contype, geom.conaffinity) == (robot.ROBOT_CONTYPE, robot.ROBOT_CONAFFINITY):
            geom.group = COLLISION_GROUP
    assets = mesh_assets()
    spec.assets = {**spec.assets, **assets}
    for file in assets:
        spec.add_mesh(name=Path(file).stem, file=file)
    for shade in SHADES:
        spec.add_material(
            name=shade.name,
            rgba=list(shade.rgba),
            specular=shade.specular,
            shininess=shade.shininess,
        )
    for side in sides:
        spec.body(f"{side}_flange").add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            fromto=[0, 0, 0, 0, 0, robot.HAND_MOUNT_GAP_M],
            size=[ADAPTER_RADIUS_M, 0, 0],
            material="panda_dark",
            **_VISUAL_GEOM,
        )
        for body_name, meshes in {**panda_meshes(), **hand_meshes(side)}.items():
            body = spec.body(f"{side}_{body_name}")
            for mesh, material in meshes:
                body.add_geom(
                    type=mujoco.mjtGeom.mjGEOM_MESH,
                    meshname=mesh,
                    material=material,
                    **_VISUAL_GEOM,
                )


def model_from_xml(xml: str) -> mujoco.MjModel:
    """Compile an env's MJCF (`env.model_xml`), with the robot's mesh files if it uses them."""
    return mujoco.MjModel.from_xml_string(xml, mesh_assets() if "<mesh" in xml else None)
