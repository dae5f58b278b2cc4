"""Fixtures of the API tests: one real dexdash server (uvicorn on a free loopback port, in a
thread of this process, with real spawned workers) shared by them; helpers in
api_fixtures.py."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

# With --import-mode=importlib pytest leaves sys.path alone; the test modules of this
# directory import their shared helpers from api_fixtures.py.
sys.path.insert(0, str(Path(__file__).parent))

from api_fixtures import EventReader, RunningServer, shared_settings, start_server, write_replay


@pytest.fixture(scope="session")
def server(tmp_path_factory) -> Iterator[RunningServer]:
    running = start_server(shared_settings(tmp_path_factory.mktemp("runs")))
    yield running
    running.stop()


@pytest.fixture
def client(server) -> Iterator[httpx.Client]:
    """A client with the token; every job still active when the test ends is cancelled."""
    with server.client() as c:
        yield c
        for status in ("queued", "running"):
            for job in c.get("/api/jobs", params={"status": status, "limit": 500}).json()["data"]:
                c.delete(f"/api/jobs/{job['id']}")


@pytest.fixture
def events(server) -> Iterator[EventReader]:
    reader = EventReader(server.url)
    yield reader
    reader.close()


@pytest.fixture(scope="session")
def hold_dataset(tmp_path_factory) -> Path:
    return write_replay(tmp_path_factory.mktemp("replay") / "hold.hdf5", expert_first=False)


@pytest.fixture(scope="session")
def expert_then_hold_dataset(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "expert_then_hold.hdf5"
    return write_replay(path, expert_first=True)
