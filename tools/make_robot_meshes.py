"""Make the robot's visual meshes (`dexdash/sim/assets/robot/`) from MuJoCo Menagerie's models.

Run offline, once, in a virtual environment of its own (dexdash itself never needs these
packages: MuJoCo reads the OBJ files it writes):

    python -m venv /tmp/meshvenv && /tmp/meshvenv/bin/pip install trimesh pymeshlab numpy
    /tmp/meshvenv/bin/python tools/make_robot_meshes.py \
        --panda <copy of menagerie>/franka_emika_panda --leap <copy of menagerie>/leap_hand

The shipped meshes were made (with trimesh 5.2.5, pymeshlab 2025.7.post1, numpy 2.4.6; the
output is the same run after run) from these vendored copies of Menagerie's folders:
- `franka_emika_panda/` of github.com/NikonPic/mjctrl at
  9f99bb4bca623899731d92b3410da2a449b12934 (Apache-2.0);
- `assets/leap_hand/` of github.com/SAPIEN-AIT/Binocular-Teleop at
  4a63af19ce03b8f933096441588afb6e9b8ac814 (MIT; Menagerie's 2025-02-06 LEAP appearance).

What it does:
- Panda: per link, the visual parts of `panda.xml` are merged into one light mesh (white,
  off-white) and one dark mesh (black, grey, the small blue and green lights), each
  decimated to `PANDA_FACES`. The link frames are Menagerie's, which are dexdash's.
- LEAP: each visual geom of `right_hand.xml` / `left_hand.xml` is moved into its body's
  frame (its `pos` / `quat` applied to the vertices) and decimated to `LEAP_FACES`. The
  finger parts are the same in both hands. The left palm mesh is missing from the public
  copies, so it is the right palm mirrored (`LEFT_FROM_RIGHT_PALM`), its faces' winding
  reversed so that their normals point outwards again.
- Vertices are written in metres with 5 decimals (10 micrometres), faces as triangles.

It also copies the two LICENSE files and writes NOTICE.md (sources, what was changed).
"""

from __future__ import annotations

import argparse
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymeshlab
import trimesh

OUT = Path(__file__).resolve().parents[1] / "dexdash" / "sim" / "assets" / "robot"

PANDA_SOURCE = "github.com/NikonPic/mjctrl@9f99bb4bca623899731d92b3410da2a449b12934"
LEAP_SOURCE = "github.com/SAPIEN-AIT/Binocular-Teleop@4a63af19ce03b8f933096441588afb6e9b8ac814"

PANDA_LIGHT = {"white", "off_white"}
# Faces per Panda link and colour, at most. The budget: a 256 x 256 agentview frame with the
# meshes costs at most 2x the primitive frame on a CPU rasteriser (bench/bench_env.py).
PANDA_FACES = {"light": 800, "dark": 300}
# Faces per LEAP part, at most (a finger link covers a few hundred pixels of a camera frame).
LEAP_FACES = {"palm_right": 1000, "distal": 200, "thumb_base": 200}
LEAP_DEFAULT_FACES = 300

# Menagerie body name -> dexdash body name (`dexdash.sim.robot`), per hand.
LEAP_BODIES = {
    "palm": "palm_body",
    **{f"{f}_{a}": f"{f}_{b}" for f in ("if", "mf", "rf")
       for a, b in (("bs", "mcp"), ("px", "pip"), ("md", "dip"), ("ds", "tip"))},
    "th_mp": "th_base",
    "th_bs": "th_pip",
    "th_px": "th_dip",
    "th_ds": "th_tip",
}  # fmt: skip
# The left palm frame from the right one: the index, middle and ring fingers are the same
# parts at the same orientation in both hands, so their centre lines mirror across the
# palm's y axis: x and z shift, y reflects (the fingertip sites of the open hands give
# x_L = x_R - 0.07547895, y_L = -0.0934822 - y_R, z_L = z_R + 0.02652329).
LEFT_FROM_RIGHT_PALM = (np.diag([1.0, -1.0, 1.0]), np.array([-0.07547895, -0.0934822, 0.02652329]))


@dataclass(frozen=True)
class Part:
    """One visual geom of a Menagerie model: its mesh file, pose in its body and colour."""

    body: str
    mesh_file: Path
    pos: np.ndarray
    quat: np.ndarray
    material: str


def _floats(text: str | None, default: tuple[float, ...]) -> np.ndarray:
    return np.array([float(x) for x in text.split()] if text else default, dtype=float)


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = quat / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def visual_parts(xml_path: Path, mesh_dir: Path) -> list[Part]:
    """Every visual mesh geom of an MJCF file (class `visual`, or a fingertip pad)."""
    root = ET.parse(xml_path).getroot()
    files = {}
    for mesh in root.iter("mesh"):
        file = mesh.get("file", "")
        files[mesh.get("name") or Path(file).stem] = mesh_dir / Path(file).name
    pads = {"tip": "tip", "thumb_tip": "thumb_tip"}  # pad classes name their mesh
    parts = []
    for body in root.iter("body"):
        for geom in body.findall("geom"):
            cls = geom.get("class", "")
            if cls != "visual" and cls not in pads:
                continue
            mesh = geom.get("mesh") or pads[cls]
            parts.append(
                Part(
                    body=body.get("name", ""),
                    mesh_file=files[mesh],
                    pos=_floats(geom.get("pos"), (0, 0, 0)),
                    quat=_floats(geom.get("quat"), (1, 0, 0, 0)),
                    material=geom.get("material") or ("white" if cls in pads else "black"),
                )
            )
    return parts


def load_in_body(part: Part) -> trimesh.Trimesh:
    """The part's mesh, vertices merged, in its body's frame."""
    raw = trimesh.load(part.mesh_file, force="mesh", process=False)
    vertices = raw.vertices @ _quat_to_mat(part.quat).T + part.pos
    return trimesh.Trimesh(vertices, raw.faces, process=True)


def decimate(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """Quadric edge collapse down to `max_faces` (MeshLab's; the CAD parts have open
    borders and thin features that simpler decimators stop at)."""
    if len(mesh.faces) <= max_faces:
        return mesh
    meshes = pymeshlab.MeshSet()
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    meshes.add_mesh(pymeshlab.Mesh(vertices, np.ascontiguousarray(mesh.faces, dtype=np.int32)))
    # Duplicate and zero-area faces make the decimation crash; the CAD exports have some.
    meshes.meshing_remove_duplicate_faces()
    meshes.meshing_remove_null_faces()
    meshes.meshing_remove_unreferenced_vertices()
    meshes.meshing_decimation_quadric_edge_collapse(
        targetfacenum=max_faces, preservenormal=True, planarquadric=True, qualitythr=0.3
    )
    out = meshes.current_mesh()
    return trimesh.Trimesh(out.vertex_matrix(), out.face_matrix(), process=True)


def write_obj(mesh: trimesh.Trimesh, path: Path) -> None:
    lines = [f"# {path.stem}: {len(mesh.faces)} faces; see NOTICE.md"]
    lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")


def make_panda(src: Path, out: Path) -> list[str]:
    groups: dict[str, list[trimesh.Trimesh]] = {}
    for part in visual_parts(src / "panda.xml", src / "assets"):
        if not part.body.startswith("link"):
            continue  # the gripper: dexdash's arms carry LEAP hands
        shade = "light" if part.material in PANDA_LIGHT else "dark"
        groups.setdefault(f"panda_{part.body}_{shade}", []).append(load_in_body(part))
    written = []
    for name, meshes in sorted(groups.items()):
        shade = name.rsplit("_", 1)[1]
        mesh = decimate(trimesh.util.concatenate(meshes), PANDA_FACES[shade])
        write_obj(mesh, out / f"{name}.obj")
        written.append(f"{name}.obj: {len(mesh.faces)} faces")
    return written


def _leap_name(side: str, part: Part, shared: set[str]) -> str:
    stem = part.mesh_file.stem
    body = LEAP_BODIES[part.body]
    # A finger part is one file for all fingers and both hands; the palm and the thumb's
    # first link differ between the hands.
    return f"leap_{stem}" if stem in shared else f"leap_{side}_{body}"


def make_leap(src: Path, out: Path) -> list[str]:
    written: dict[str, str] = {}
    right = visual_parts(src / "right_hand.xml", src / "assets")
    left = visual_parts(src / "left_hand.xml", src / "assets")
    shared = {"base", "proximal", "medial", "distal", "tip"}
    shared |= {"thumb_base", "thumb_proximal", "thumb_distal", "thumb_tip"}
    for side, parts in (("right", right), ("left", left)):
        for part in parts:
            if side == "right" and part.body == "th_mp":
                name = "leap_right_th_base"  # the finger's proximal part, posed as a thumb link
            else:
                name = _leap_name(side, part, shared)
            if name in written:
                continue  # the same file, from another finger
            if side == "left" and part.body == "palm":
                continue  # mirrored from the right palm below
            mesh = decimate(
                load_in_body(part), LEAP_FACES.get(part.mesh_file.stem, LEAP_DEFAULT_FACES)
            )
            write_obj(mesh, out / f"{name}.obj")
            written[name] = f"{name}.obj: {len(mesh.faces)} faces"
    palm = trimesh.load(out / "leap_right_palm_body.obj", force="mesh", process=False)
    mirror, offset = LEFT_FROM_RIGHT_PALM
    mirrored = trimesh.Trimesh(palm.vertices @ mirror.T + offset, palm.faces[:, ::-1], process=True)
    write_obj(mirrored, out / "leap_left_palm_body.obj")
    written["leap_left_palm_body"] = f"leap_left_palm_body.obj: {len(mirrored.faces)} faces"
    return sorted(written.values())


NOTICE = """# The robot's visual meshes

Visual meshes of the Franka Emika Panda arm and the LEAP hand, made from MuJoCo Menagerie's
models by `tools/make_robot_meshes.py` (in the source repository). dexdash draws them on
its own kinematics; collisions use dexdash's primitive geoms, not these meshes.

- `panda_*.obj`: from Menagerie's `franka_emika_panda` (derived by Menagerie from Franka
  Emika's `franka_description`), Apache License 2.0 (`LICENSE.franka_emika_panda`).
  Copy used: {panda}.
- `leap_*.obj`: from Menagerie's `leap_hand` (derived by Menagerie from the LEAP hand's
  public URDF), MIT License, Copyright 2023 Ananye Agarwal (`LICENSE.leap_hand`).
  Copy used: {leap}.

Changes made: each link's visual parts merged by colour (Panda: light and dark; the gripper
left out), each part moved into its body's frame, decimated (MeshLab's quadric edge
collapse) to at most 1000 faces a file, written as OBJ with 10-micrometre vertex
precision, normals and texture coordinates dropped (MuJoCo computes the normals). The left
LEAP palm (`leap_left_palm_body.obj`) is the right palm mirrored across the palm's y axis,
its face winding reversed.

Faces per file:
{faces}
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--panda", type=Path, required=True, help="Menagerie's franka_emika_panda")
    parser.add_argument("--leap", type=Path, required=True, help="Menagerie's leap_hand")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for old in args.out.glob("*.obj"):
        old.unlink()
    written = make_panda(args.panda, args.out) + make_leap(args.leap, args.out)
    shutil.copy(args.panda / "LICENSE", args.out / "LICENSE.franka_emika_panda")
    shutil.copy(args.leap / "LICENSE", args.out / "LICENSE.leap_hand")
    faces = "\n".join(f"- {line}" for line in written)
    text = NOTICE.format(panda=PANDA_SOURCE, leap=LEAP_SOURCE, faces=faces)
    (args.out / "NOTICE.md").write_text(text)
    print(faces)


if __name__ == "__main__":
    main()
