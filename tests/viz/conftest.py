"""Fixtures of the viewer tests: a real viewer (viser on a free loopback port, the pose
channel on another) per test, and real websocket clients; helpers in
tests/helpers/viz.py and tests/helpers/viser_client.py."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from dexdash.viz import Viewer
from tests.helpers.viser_client import ViserTestClient


@pytest.fixture
def runs_dir(tmp_path: Path) -> Path:
    path = tmp_path / "runs"
    path.mkdir()
    return path


@pytest.fixture
def viewer(runs_dir: Path) -> Iterator[Viewer]:
    with Viewer(port=0, runs_dir=runs_dir) as running:
        yield running


@pytest.fixture
def connect(viewer: Viewer) -> Iterator[Callable[[], ViserTestClient]]:
    """Open websocket clients to the viewer (closed at the end of the test)."""
    clients: list[ViserTestClient] = []

    def open_client() -> ViserTestClient:
        client = ViserTestClient(viewer.port)
        clients.append(client)
        return client

    yield open_client
    for client in clients:
        client.close()
