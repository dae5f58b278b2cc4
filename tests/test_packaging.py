"""The package as users get it: the listed packages are the tree's, and `dexdash serve` serves
the dashboard page (the repository's top-level `web/`) from a wheel install and from this
(editable or source) install."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from dexdash.api.app import web_dir
from tests.helpers.server import serve_process

REPO = Path(__file__).resolve().parents[1]
PAGE_FILES = ("index.html", "app.js", "style.css", "operator.html", "operator_view.js", "health.js")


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


def test_a_wheel_install_serves_the_page(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(wheels), str(REPO)],
        check=True, cwd=tmp_path,
    )  # fmt: skip
    (wheel,) = wheels.glob("dexdash-*.whl")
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
