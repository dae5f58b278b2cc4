"""The package as users get it: the listed packages are the tree's, the wheel carries the
robot's meshes with their licenses and stays small, and `dexdash serve` serves the dashboard
page (the repository's top-level `web/`) from a wheel install and from this (editable or
source) install."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from dexdash.api.app import web_dir
from dexdash.sim import robot_visuals
from tests.helpers.server import serve_process

REPO = Path(__file__).resolve().parents[1]
PAGE_FILES = ("index.html", "app.js", "style.css", "operator.html", "operator_view.js", "health.js")
# The wheel is 22.9 MiB: mostly the three bundled demo checkpoints; the robot's meshes and
# licenses are 0.37 MB, 0.13 MB compressed.
MAX_WHEEL_MB = 30


def _path_of(name: str) -> str:
    """Where the server serves a page file (the pages at their routes)."""
    return {"index.html": "/", "operator.html": "/operator/somejob"}.get(name, f"/{name}")


def test_the_listed_packages_are_the_packages_of_the_tree():
    import tomllib  # Python 3.11+, as the suite's machines run

    listed = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    found = {
        ".".join(init.parent.relative_to(REPO).parts) for init in (REPO / "dexdash").rglob("*.py")
        if init.name == "__init__.py"
    }  # fmt: skip
    assert sorted(listed) == sorted(found | {"dexdash.web"})


def test_this_install_serves_the_page_from_the_repository(client):
    assert web_dir() == REPO / "web"
    for name in PAGE_FILES:
        response = client.get(_path_of(name))
        assert response.status_code == 200
        assert response.content == (REPO / "web" / name).read_bytes()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    wheels = tmp_path_factory.mktemp("wheels")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(wheels), str(REPO)],
        check=True, cwd=wheels,
    )  # fmt: skip
    (built,) = wheels.glob("dexdash-*.whl")
    return built


def test_the_wheel_carries_the_robot_meshes_and_their_licenses(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = sorted(p.name for p in robot_visuals.ASSET_DIR.iterdir())
    assert {"LICENSE.franka_emika_panda", "LICENSE.leap_hand", "NOTICE.md"} <= set(shipped)
    assert {f"dexdash/sim/assets/robot/{name}" for name in shipped} <= names
    assert len(robot_visuals.mesh_assets()) == 27
    assert wheel.stat().st_size < MAX_WHEEL_MB * 2**20, f"{wheel.stat().st_size / 2**20:.1f} MB"


def test_a_wheel_install_serves_the_page(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
         str(wheel)],
        check=True, cwd=tmp_path,
    )  # fmt: skip
    # The wheel's copy comes first on the path, ahead of this checkout's editable finder.
    env = {**os.environ, "PYTHONPATH": str(target), "MUJOCO_GL": "egl"}
    where = subprocess.run(
        [sys.executable, "-c", "from dexdash.api.app import web_dir; print(web_dir())"],
        check=True, capture_output=True, text=True, env=env, cwd=tmp_path,
    ).stdout.strip()  # fmt: skip
    assert Path(where) == target / "dexdash" / "web"
    with serve_process(tmp_path / "runs", "--no_viewer", workers=1, env=env) as (_, served):
        for name in PAGE_FILES:
            response = served.get(_path_of(name))
            assert response.status_code == 200
            assert response.content == (REPO / "web" / name).read_bytes()
