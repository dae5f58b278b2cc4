"""The robot's looks: Menagerie's meshes sit on the links, the left hand is the mirror of the
right, and the meshes change nothing of the physics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexdash.contract import PANDA_HOME_QPOS, SIDES
from dexdash.errors import UnknownNameError
from dexdash.sim import robot_visuals, workcell
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.robot import ROBOT_CONAFFINITY, ROBOT_CONTYPE
from dexdash.sim.tasks import make_task

FINGERS = ("if", "mf", "rf")
TIPS = (*(f"{f}_tip" for f in FINGERS), "th_tip")


def _model(robot_visual: str) -> mujoco.MjModel:
    return workcell.build_model(make_task("lift_box"), robot_visual=robot_visual)[1]


@pytest.fixture(scope="module")
def meshes() -> mujoco.MjModel:
    return _model("meshes")


@pytest.fixture(scope="module")
def primitive() -> mujoco.MjModel:
    return _model("primitive")


def _posed(model: mujoco.MjModel, hand_q: float = 0.0) -> mujoco.MjData:
    """Arms at home, every hand joint at `hand_q`."""
    data = mujoco.MjData(model)
    for side in SIDES:
        for i, q in enumerate(PANDA_HOME_QPOS):
            data.qpos[model.joint(f"{side}_joint{i + 1}").qposadr[0]] = q
        for k in range(16):
            data.qpos[model.joint(f"{side}_leap_{k}").qposadr[0]] = hand_q
    mujoco.mj_forward(model, data)
    return data


def _mesh_geoms(model: mujoco.MjModel, body: str) -> list[int]:
    body_id = model.body(body).id
    return [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == body_id and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
    ]


def _vertices_in_body(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """A mesh geom's vertices in its body's frame."""
    mesh = model.geom_dataid[geom]
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[geom])
    return model.mesh_vert[start : start + count] @ rot.reshape(3, 3).T + model.geom_pos[geom]


def _world_box(model: mujoco.MjModel, data: mujoco.MjData, body: str) -> np.ndarray:
    """(2, 3) world bounding box of a body's meshes."""
    points = []
    for g in _mesh_geoms(model, body):
        start = model.mesh_vertadr[model.geom_dataid[g]]
        verts = model.mesh_vert[start : start + model.mesh_vertnum[model.geom_dataid[g]]]
        points.append(verts @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
    stacked = np.concatenate(points)
    return np.stack([stacked.min(axis=0), stacked.max(axis=0)])


def _palm_frame(model: mujoco.MjModel, data: mujoco.MjData, side: str, world: np.ndarray):
    body = model.body(f"{side}_palm_body").id
    return (world - data.xpos[body]) @ data.xmat[body].reshape(3, 3)


def test_the_meshes_change_no_mass_no_contact_and_no_step(meshes, primitive):
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "dof_armature"):
        np.testing.assert_array_equal(getattr(meshes, field), getattr(primitive, field), field)
    colliding = [
        g for g in range(meshes.ngeom) if meshes.geom_contype[g] or meshes.geom_conaffinity[g]
    ]
    assert len(colliding) == sum(
        1
        for g in range(primitive.ngeom)
        if primitive.geom_contype[g] or primitive.geom_conaffinity[g]
    )
    drawn_only = [g for g in range(meshes.ngeom) if g not in colliding]
    assert all(meshes.geom_group[g] in (robot_visuals.VISUAL_GROUP, 0) for g in drawn_only)
    # The same steps from the same state land on the same state, bit for bit.
    datas = [_posed(m, hand_q=0.3) for m in (meshes, primitive)]
    for model, data in zip((meshes, primitive), datas, strict=True):
        data.ctrl[:] = 0.2
        mujoco.mj_step(model, data, nstep=50)
    np.testing.assert_array_equal(datas[0].qpos, datas[1].qpos)
    np.testing.assert_array_equal(datas[0].qvel, datas[1].qvel)


def test_the_meshes_are_drawn_and_the_primitives_are_not(meshes, primitive):
    def robot_primitives(model):
        return [
            g
            for g in range(model.ngeom)
            if (model.geom_contype[g], model.geom_conaffinity[g])
            == (ROBOT_CONTYPE, ROBOT_CONAFFINITY)
        ]

    assert {int(meshes.geom_group[g]) for g in robot_primitives(meshes)} == {
        robot_visuals.COLLISION_GROUP
    }
    assert {int(primitive.geom_group[g]) for g in robot_primitives(primitive)} == {0}
    assert primitive.nmesh == 0
    mesh_geoms = np.flatnonzero(meshes.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert len(mesh_geoms) == 2 * (14 + 21)  # per side: 14 arm meshes, 21 hand meshes
    assert (meshes.geom_group[mesh_geoms] == robot_visuals.VISUAL_GROUP).all()
    assert (meshes.geom_contype[mesh_geoms] == 0).all()
    assert (meshes.geom_conaffinity[mesh_geoms] == 0).all()
    # MuJoCo's renderer and the viewer hide the collision group by default.
    assert not mujoco.MjvOption().geomgroup[robot_visuals.COLLISION_GROUP]
    assert mujoco.MjvOption().geomgroup[robot_visuals.VISUAL_GROUP]


@pytest.mark.parametrize("hand_q", [0.0, 0.8])
def test_fingertip_sites_lie_on_their_fingertip_meshes(meshes, hand_q):
    data = _posed(meshes, hand_q)
    for side in SIDES:
        for tip in TIPS:
            lo, hi = _world_box(meshes, data, f"{side}_{tip}")
            site = data.site_xpos[meshes.site(f"{side}_{tip}").id]
            assert (site > lo - 0.002).all() and (site < hi + 0.002).all(), (side, tip, lo, hi)


def test_each_link_mesh_covers_its_primitive(meshes):
    """Each hand link's capsule (or box) centre lies inside the link's meshes' box: the
    meshes are posed on the links, not beside them."""
    data = _posed(meshes, hand_q=0.5)
    for side in SIDES:
        bodies = ["palm_body", *(f"{f}_{k}" for f in FINGERS for k in ("pip", "dip", "tip"))]
        bodies += ["th_pip", "th_dip", "th_tip"]
        for body in bodies:
            lo, hi = _world_box(meshes, data, f"{side}_{body}")
            body_id = meshes.body(f"{side}_{body}").id
            (prim,) = [
                g
                for g in range(meshes.ngeom)
                if meshes.geom_bodyid[g] == body_id and meshes.geom_contype[g] == ROBOT_CONTYPE
            ]
            centre = data.geom_xpos[prim]
            assert (centre > lo - 0.003).all() and (centre < hi + 0.003).all(), (side, body)


def _mirror_from_tips(model: mujoco.MjModel, data: mujoco.MjData):
    """The map from the right palm frame to the left one that the three fingers' tips give:
    x and z shift, y reflects."""
    pairs = [
        [_palm_frame(model, data, s, data.site_xpos[model.site(f"{s}_{f}_tip").id]) for s in SIDES]
        for f in FINGERS
    ]
    right, left = (np.array(p) for p in zip(*pairs, strict=True))
    offset = np.array(
        [left[:, 0] - right[:, 0], left[:, 1] + right[:, 1], left[:, 2] - right[:, 2]]
    )
    np.testing.assert_allclose(offset, offset[:, :1].repeat(3, axis=1), atol=1e-6)
    return lambda p: np.stack([p[..., 0], -p[..., 1], p[..., 2]], axis=-1) + offset[:, 0]


def test_the_left_palm_is_the_mirror_of_the_right(meshes):
    data = _posed(meshes)
    mirror = _mirror_from_tips(meshes, data)
    (right_geom,) = _mesh_geoms(meshes, "right_palm_body")
    (left_geom,) = _mesh_geoms(meshes, "left_palm_body")
    right = mirror(_vertices_in_body(meshes, right_geom))
    left = _vertices_in_body(meshes, left_geom)
    np.testing.assert_allclose(left.min(axis=0), right.min(axis=0), atol=2e-5)
    np.testing.assert_allclose(left.max(axis=0), right.max(axis=0), atol=2e-5)
    # Reversed winding after the reflection: both palms' faces face outwards alike.
    volumes = []
    for geom in (right_geom, left_geom):
        mesh = meshes.geom_dataid[geom]
        verts = meshes.mesh_vert[meshes.mesh_vertadr[mesh] :][: meshes.mesh_vertnum[mesh]]
        faces = meshes.mesh_face[meshes.mesh_faceadr[mesh] :][: meshes.mesh_facenum[mesh]]
        a, b, c = (verts[faces[:, k]] for k in range(3))
        volumes.append(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6)
    assert volumes[0] > 0 and volumes[1] > 0
    np.testing.assert_allclose(volumes[1], volumes[0], rtol=1e-3)


def test_the_left_hand_is_the_mirror_of_the_right(meshes):
    """The whole hand, open: its meshes' box in the palm frame, mirrored, within the 2.4 mm
    by which the reference models' thumbs differ."""
    data = _posed(meshes)
    mirror = _mirror_from_tips(meshes, data)
    boxes = {}
    for side in SIDES:
        hand_bodies = [
            b
            for b in range(meshes.nbody)
            if meshes.body(b).name.startswith(f"{side}_")
            and meshes.body_rootid[b] == meshes.body(f"{side}_base").id
            and _mesh_geoms(meshes, meshes.body(b).name)
            and not meshes.body(b).name.startswith(f"{side}_link")
        ]
        corners = np.concatenate(
            [_world_box(meshes, data, meshes.body(b).name) for b in hand_bodies]
        )
        points = _palm_frame(meshes, data, side, corners)
        boxes[side] = (points.min(axis=0), points.max(axis=0))
    mirrored = mirror(np.array(boxes["right"]))
    np.testing.assert_allclose(boxes["left"][0], mirrored.min(axis=0), atol=0.004)
    np.testing.assert_allclose(boxes["left"][1], mirrored.max(axis=0), atol=0.004)


def test_the_model_xml_names_no_path_and_compiles_again():
    env = BimanualEnv("lift_box", robot_visual="meshes")
    xml = env.model_xml
    assert 'file="panda_link0_light.obj"' in xml and str(robot_visuals.ASSET_DIR) not in xml
    again = robot_visuals.model_from_xml(xml)
    assert (again.nmesh, again.ngeom) == (env.model.nmesh, env.model.ngeom)
    primitive = BimanualEnv("lift_box", robot_visual="primitive")
    state = primitive.get_state()
    env.reset_to(state)  # a primitive-look recording loads its own model
    assert env.model.nmesh == 0
    env.close()
    primitive.close()


def test_the_look_is_an_env_option():
    env = BimanualEnv("lift_box", robot_visual="primitive")
    assert env.serialize()["env_kwargs"]["robot_visual"] == "primitive"
    env.close()
    with pytest.raises(UnknownNameError, match="robot visual 'fancy'; valid: meshes, primitive"):
        BimanualEnv("lift_box", robot_visual="fancy")


def test_the_meshes_show_in_frames():
    frames = {}
    for look in ("meshes", "primitive"):
        env = BimanualEnv("lift_box", robot_visual=look)
        frames[look] = env.render(height=96, width=96).astype(int)
        env.close()
    assert np.abs(frames["meshes"] - frames["primitive"]).sum(axis=-1).astype(bool).mean() > 0.02
