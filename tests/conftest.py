"""Test setup shared by the whole suite: the GL backend, one headless browser, and one real
dexdash server (uvicorn on a free loopback port, in a thread of this process, with real
spawned workers) for the tests of the API, the HTTP client and the dashboard."""

import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.helpers.replay import write_replay
from tests.helpers.server import EventReader, RunningServer, shared_settings, start_server

# MuJoCo picks its GL backend when first imported: headless EGL unless the caller chose.
os.environ.setdefault("MUJOCO_GL", "egl")

# Real headless Chromium (`apt-get install -y chromium`, as .ci/run does), driven by
# Playwright; its own browser download is not used. Software WebGL: no GPU here.
CHROMIUM = os.environ.get("DEXDASH_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
ACTIVE_STATUSES = ("queued", "running", "awaiting_operator")


@pytest.fixture(scope="session")
def browser():
    """One browser for the session: Playwright's sync API allows one driver per thread."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).is_file():
        pytest.fail(f"no browser at {CHROMIUM}: apt-get install -y chromium (see .ci/run)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture(scope="session")
def server(tmp_path_factory) -> Iterator[RunningServer]:
    """The suite's shared server: the token, two workers, fast events, the viewer on."""
    running = start_server(shared_settings(tmp_path_factory.mktemp("runs")))
    yield running
    running.stop()


def cancel_active_jobs(client: httpx.Client) -> None:
    """Cancel every job still queued, running or waiting for its operator (a job left
    holding the robot would keep the next test's real-robot job waiting). A duel that runs
    blind at the robot hides its jobs from the list: it is cancelled as a duel."""
    for duel in client.get("/api/duels", params={"limit": 200}).json()["data"]:
        if duel["blind"]:
            client.delete(f"/api/duels/{duel['id']}")
    for status in ACTIVE_STATUSES:
        for job in client.get("/api/jobs", params={"status": status, "limit": 500}).json()["data"]:
            client.delete(f"/api/jobs/{job['id']}")


@pytest.fixture
def client(server) -> Iterator[httpx.Client]:
    """A client of the shared server with the token; jobs still active at the end of the
    test are cancelled."""
    with server.client() as c:
        yield c
        cancel_active_jobs(c)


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
