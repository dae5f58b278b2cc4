"""The bimanual robot built in code with `mujoco.MjSpec`: two Franka Panda arms, two LEAP hands.

Every number comes from the public models (Menagerie's `panda_nohand.xml`, the LEAP hand
MJCF of mink's examples); links are primitive geoms, which carry the masses and the
contacts. `dexdash.sim.robot_visuals` dresses them in Menagerie's meshes for the cameras.

Naming, for a side `s` in ("right", "left"):
- arm joints and actuators `s_joint1` .. `s_joint7`;
- hand joints and actuators `s_leap_0` .. `s_leap_15`, numbered in LEAP hardware order;
- sites `s_palm` (the end-effector frame the action commands: x along the fingers,
  z out of the palm face) and fingertip sites `s_if_tip`, `s_mf_tip`, `s_rf_tip`, `s_th_tip`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from dexdash.contract import ARM_DOF, HAND_DOF, PANDA_HOME_QPOS

# Collision filtering: robot geoms collide with the world and objects but not with each other
# (an arm never needs to push its own links apart; it keeps the contact count small).
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 2
WORLD_CONTYPE, WORLD_CONAFFINITY = 2, 3

RIGHT_RGBA = (0.80, 0.32, 0.26, 1.0)
LEFT_RGBA = (0.24, 0.45, 0.80, 1.0)
ARM_RGBA = (0.92, 0.92, 0.94, 1.0)
JOINT_RGBA = (0.25, 0.25, 0.28, 1.0)


@dataclass(frozen=True)
class PandaLink:
    name: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    joint_range: tuple[float, float] | None
    mass_kg: float


PANDA_LINKS = (
    PandaLink("link0", (0, 0, 0), (1, 0, 0, 0), None, 0.629769),
    PandaLink("link1", (0, 0, 0.333), (1, 0, 0, 0), (-2.8973, 2.8973), 4.970684),
    PandaLink("link2", (0, 0, 0), (1, -1, 0, 0), (-1.7628, 1.7628), 0.646926),
    PandaLink("link3", (0, -0.316, 0), (1, 1, 0, 0), (-2.8973, 2.8973), 3.228604),
    PandaLink("link4", (0.0825, 0, 0), (1, 1, 0, 0), (-3.0718, -0.0698), 3.587895),
    PandaLink("link5", (-0.0825, 0.384, 0), (1, -1, 0, 0), (-2.8973, 2.8973), 1.225946),
    PandaLink("link6", (0, 0, 0), (1, 1, 0, 0), (-0.0175, 3.7525), 1.666555),
    PandaLink("link7", (0.088, 0, 0), (1, 1, 0, 0), (-2.8973, 2.8973), 0.735522),
)
PANDA_FLANGE_POS = (0.0, 0.0, 0.107)
PANDA_FLANGE_QUAT = (0.3826834, 0.0, 0.0, 0.9238795)
# (kp, kv, force limit N·m) per joint.
PANDA_GAINS = (
    (4500, 450, 87),
    (4500, 450, 87),
    (3500, 350, 87),
    (3500, 350, 87),
    (2000, 200, 12),
    (2000, 200, 12),
    (2000, 200, 12),
)
PANDA_ARMATURE = 0.1
PANDA_DAMPING = 1.0
# The dark links (0 and 7) are 4 mm thinner than the white links they join, so that where
# two capsule ends meet, one surface is inside the other: equal radii make the two caps
# coincide and the renderer shows a speckle of both colours (z-fighting).
PANDA_LINK_RADIUS_M = (0.056, 0.06, 0.06, 0.06, 0.06, 0.045, 0.045, 0.041)


@dataclass(frozen=True)
class HandBody:
    """One body of a LEAP hand; `parent` None means the palm."""

    name: str
    parent: str | None
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    joint: int  # LEAP hardware index
    joint_range: tuple[float, float]
    mass_kg: float
    child_pos: tuple[float, float, float]  # where the next link (or the tip) starts
    tip_site: str | None = None


_FINGER_CHAIN = (
    # (suffix, pos, quat, joint offset in the finger's 4-block, range, mass, child/tip pos)
    ("mcp", None, (1, 1, 1, -1), 1, (-0.314, 2.23), 0.044, (-0.0122, 0.0381, 0.0145)),
    (
        "pip",
        (-0.0122, 0.0381, 0.0145),
        (1, -1, -1, 1),
        0,
        (-1.047, 1.047),
        0.032,
        (0.015, 0.0143, -0.013),
    ),
    (
        "dip",
        (0.015, 0.0143, -0.013),
        (1, 1, -1, 1),
        2,
        (-0.506, 1.885),
        0.037,
        (0.0, -0.0361, 0.0002),
    ),
    ("tip", (0.0, -0.0361, 0.0002), (1, 0, 0, 0), 3, (-0.366, 2.042), 0.016, (0.0, -0.04, 0.015)),
)
_FINGER_NAMES = ("if", "mf", "rf")
# Positions of each finger's MCP body in the palm frame, per side.
_MCP_POS = {
    "right": (
        (-0.00709525, 0.0230578, -0.0187224),
        (-0.00709525, -0.0223922, -0.0187224),
        (-0.00709525, -0.0678422, -0.0187224),
    ),
    "left": (
        (-0.0825742, -0.08574, 0.00780089),
        (-0.0825742, -0.04029, 0.00780089),
        (-0.0825742, 0.00515999, 0.00780089),
    ),
}
_THUMB = {
    "right": (
        (
            "th_base",
            (-0.0693952, -0.00124224, -0.0216224),
            (1, 0, 1, 0),
            12,
            (-0.349, 2.094),
            0.032,
            (0.0, 0.0143, -0.013),
        ),
        (
            "th_pip",
            (0.0, 0.0143, -0.013),
            (1, 1, -1, 1),
            13,
            (-0.47, 2.443),
            0.01,
            (0.0, 0.0145, -0.017),
        ),
    ),
    "left": (
        (
            "th_base",
            (-0.144874, -0.09004, 0.00490089),
            (1, 0, 1, 0),
            12,
            (-2.094, 0.349),
            0.032,
            (0.0, -0.0141, -0.013),
        ),
        (
            "th_pip",
            (0.0, -0.0141, -0.013),
            (1, -1, -1, -1),
            13,
            (-2.443, 0.47),
            0.01,
            (0.0, 0.0145, -0.017),
        ),
    ),
}
_THUMB_DISTAL = (
    ("th_dip", (0.0, 0.0145, -0.017), (1, -1, 0, 0), 14, (-1.2, 1.9), 0.038, (0.0, 0.0466, 0.0002)),
    (
        "th_tip",
        (0.0, 0.0466, 0.0002),
        (0, 0, 0, 1),
        15,
        (-1.34, 1.88),
        0.049,
        (0.0, -0.045, -0.015),
    ),
)
LEAP_KP = 20.0
LEAP_FORCE_LIMIT_NM = 0.95
LEAP_ARMATURE = 0.01
LEAP_PALM_MASS_KG = 0.237
FINGER_RADIUS_M = 0.011

# The palm (palm_lower) frame has the fingers along +x and the palm face towards -z. Each hand
# is mounted so that the fingers continue the flange's z axis, like a hand at a wrist, and so
# that at the arms' home pose both palms face inwards, towards the other hand.
HAND_MOUNT_QUAT = {
    "right": (0.0, 0.70710678, 0.0, 0.70710678),
    "left": (0.70710678, 0.0, -0.70710678, 0.0),
}
HAND_MOUNT_GAP_M = 0.04  # from the flange to the wrist end of the palm


def hand_bodies(side: str) -> tuple[HandBody, ...]:
    """The LEAP hand of one side as a flat, parent-first list of bodies."""
    bodies: list[HandBody] = []
    for finger, mcp_pos in zip(_FINGER_NAMES, _MCP_POS[side], strict=True):
        parent = None
        for k, (suffix, pos, quat, joint_offset, rng, mass, child) in enumerate(_FINGER_CHAIN):
            name = f"{finger}_{suffix}"
            block = _FINGER_NAMES.index(finger) * 4
            bodies.append(
                HandBody(
                    name=name,
                    parent=parent,
                    pos=mcp_pos if pos is None else pos,
                    quat=quat,
                    joint=block + joint_offset,
                    joint_range=rng,
                    mass_kg=mass,
                    child_pos=child,
                    tip_site=f"{finger}_tip" if k == len(_FINGER_CHAIN) - 1 else None,
                )
            )
            parent = name
    parent = None
    chain = (*_THUMB[side], *_THUMB_DISTAL)
    for k, (name, pos, quat, joint, rng, mass, child) in enumerate(chain):
        bodies.append(
            HandBody(
                name=name,
                parent=parent,
                pos=pos,
                quat=quat,
                joint=joint,
                joint_range=rng,
                mass_kg=mass,
                child_pos=child,
                tip_site="th_tip" if k == len(chain) - 1 else None,
            )
        )
        parent = name
    return tuple(bodies)


def _palm_box(side: str) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half sizes of the palm box, spanned by the finger and thumb bases."""
    bases = np.array([*_MCP_POS[side], _THUMB[side][0][1]])
    lo = bases.min(axis=0) + np.array([-0.03, -0.015, 0.0])
    hi = bases.max(axis=0) + np.array([0.005, 0.015, 0.0])
    centre = (lo + hi) / 2
    centre[2] = bases[:, 2].mean()
    half = (hi - lo) / 2
    half[2] = 0.015
    return centre, half


def _capsule_to(
    body: mujoco.MjsBody, end: tuple[float, float, float], radius: float, **kw: Any
) -> None:
    end_arr = np.asarray(end, dtype=float)
    if np.linalg.norm(end_arr) < 1e-6:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], **kw)
    else:
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, 0, 0, *end_arr],
            size=[radius, 0, 0],
            **kw,
        )


def _robot_geom_kw(rgba: tuple[float, ...], mass_kg: float) -> dict:
    return {
        "rgba": list(rgba),
        "mass": mass_kg,
        "contype": ROBOT_CONTYPE,
        "conaffinity": ROBOT_CONAFFINITY,
        "friction": [1.5, 0.02, 0.002],
        "condim": 4,
    }


def add_panda(
    spec: mujoco.MjSpec, side: str, base_pos: Sequence[float], base_quat: Sequence[float]
) -> mujoco.MjsBody:
    """Add one Panda arm with its actuators under the world body; returns its flange body."""
    parent = spec.worldbody.add_body(name=f"{side}_base", pos=list(base_pos), quat=list(base_quat))
    links = PANDA_LINKS
    for i, link in enumerate(links):
        body = parent.add_body(name=f"{side}_{link.name}", pos=list(link.pos), quat=list(link.quat))
        body.gravcomp = 1.0
        child_pos = links[i + 1].pos if i + 1 < len(links) else PANDA_FLANGE_POS
        rgba = JOINT_RGBA if i in (0, 7) else ARM_RGBA
        _capsule_to(body, child_pos, PANDA_LINK_RADIUS_M[i], **_robot_geom_kw(rgba, link.mass_kg))
        if link.joint_range is not None:
            j = body.add_joint(
                name=f"{side}_joint{i}",
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=[0, 0, 1],
                range=list(link.joint_range),
                armature=PANDA_ARMATURE,
                damping=PANDA_DAMPING,
            )
            kp, kv, force = PANDA_GAINS[i - 1]
            act = spec.add_actuator(
                name=j.name,
                target=j.name,
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                ctrlrange=list(link.joint_range),
                forcerange=[-force, force],
            )
            act.set_to_position(kp=kp, kv=kv)
        parent = body
    return parent.add_body(
        name=f"{side}_flange", pos=list(PANDA_FLANGE_POS), quat=list(PANDA_FLANGE_QUAT)
    )


def add_leap_hand(spec: mujoco.MjSpec, flange: mujoco.MjsBody, side: str) -> None:
    """Add one LEAP hand (16 position-servoed joints) at an arm's flange."""
    rgba = RIGHT_RGBA if side == "right" else LEFT_RGBA
    centre, half = _palm_box(side)
    wrist_x = centre[0] - half[0]
    # Mount: the wrist end of the palm sits HAND_MOUNT_GAP_M beyond the flange, centred on it.
    mount_flat = np.zeros(9)
    mujoco.mju_quat2Mat(mount_flat, np.array(HAND_MOUNT_QUAT[side]))
    mount_rot = mount_flat.reshape(3, 3)
    palm_anchor = np.array([wrist_x, centre[1], centre[2]])
    mount_pos = np.array([0, 0, HAND_MOUNT_GAP_M]) - mount_rot @ palm_anchor
    palm = flange.add_body(
        name=f"{side}_palm_body", pos=list(mount_pos), quat=list(HAND_MOUNT_QUAT[side])
    )
    palm.gravcomp = 1.0
    palm.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=list(centre),
        size=list(half),
        **_robot_geom_kw(rgba, LEAP_PALM_MASS_KG),
    )
    # The palm site lies on the palm face; x along the fingers, z out of the face.
    face = centre - np.array([0.0, 0.0, half[2]])
    palm.add_site(name=f"{side}_palm", pos=list(face), quat=[0, 1, 0, 0], size=[0.01, 0, 0])
    palm.add_camera(
        name=f"{side}_wrist",
        pos=list(face + np.array([-0.03, 0.0, -0.05])),
        # Looks along the fingers (+x of the palm), tilted 30 degrees towards the palm face.
        xyaxes=[0, 1, 0, -0.5, 0, -0.866],
        fovy=75,
    )

    made: dict[str, mujoco.MjsBody] = {}
    for hb in hand_bodies(side):
        parent = palm if hb.parent is None else made[hb.parent]
        body = parent.add_body(name=f"{side}_{hb.name}", pos=list(hb.pos), quat=list(hb.quat))
        body.gravcomp = 1.0
        made[hb.name] = body
        jname = f"{side}_leap_{hb.joint}"
        body.add_joint(
            name=jname,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, -1],
            range=list(hb.joint_range),
            armature=LEAP_ARMATURE,
        )
        _capsule_to(body, hb.child_pos, FINGER_RADIUS_M, **_robot_geom_kw(rgba, hb.mass_kg))
        if hb.tip_site is not None:
            body.add_site(name=f"{side}_{hb.tip_site}", pos=list(hb.child_pos), size=[0.006, 0, 0])
    for k in range(HAND_DOF):
        jname = f"{side}_leap_{k}"
        rng = next(hb.joint_range for hb in hand_bodies(side) if hb.joint == k)
        act = spec.add_actuator(
            name=jname,
            target=jname,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrlrange=list(rng),
            forcerange=[-LEAP_FORCE_LIMIT_NM, LEAP_FORCE_LIMIT_NM],
        )
        act.set_to_position(kp=LEAP_KP, dampratio=1.0)


def arm_joint_names(side: str) -> list[str]:
    return [f"{side}_joint{i}" for i in range(1, ARM_DOF + 1)]


def hand_joint_names(side: str) -> list[str]:
    """Hand joint names in LEAP hardware index order."""
    return [f"{side}_leap_{k}" for k in range(HAND_DOF)]


def new_spec(model_name: str = "dexdash_bimanual") -> mujoco.MjSpec:
    """An empty spec with dexdash's physics options (radians, 2 ms implicit-fast steps)."""
    spec = mujoco.MjSpec()
    spec.modelname = model_name
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    return spec


ARM_BASE_Y_M = 0.32
ARM_BASE_X_M = 0.0


def add_bimanual_robot(spec: mujoco.MjSpec, *, base_z_m: float) -> None:
    """Both arms, side by side on the table's back edge, facing +x, each with its hand."""
    for side, y in (("right", -ARM_BASE_Y_M), ("left", ARM_BASE_Y_M)):
        flange = add_panda(spec, side, (ARM_BASE_X_M, y, base_z_m), (1, 0, 0, 0))
        add_leap_hand(spec, flange, side)


def home_qpos(side: str) -> np.ndarray:
    return PANDA_HOME_QPOS.copy()
