"""Fixtures of the dashboard tests: a real server with a token, and pages of real headless
Chromium (the session's `browser`, tests/conftest.py). Screenshots of the main views are
saved under `test-artifacts/` (or `$DEXDASH_TEST_ARTIFACTS`)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "api"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from api_fixtures import TOKEN, RunningServer, shared_settings, start_server


@pytest.fixture(scope="session")
def web_server(tmp_path_factory) -> Iterator[RunningServer]:
    running = start_server(shared_settings(tmp_path_factory.mktemp("web-runs")))
    yield running
    running.stop()


@pytest.fixture
def new_page(browser, web_server):
    """`new_page(token=TOKEN)`: a page of the dashboard in a fresh browser context (its own
    storage), with the token already given unless `token=None`. Page errors fail the test."""
    contexts = []
    errors: list[str] = []

    def make(token: str | None = TOKEN, width: int = 1400, height: int = 950):
        context = browser.new_context(viewport={"width": width, "height": height})
        if token is not None:
            context.add_init_script(f"localStorage.setItem('dexdash-token', {token!r})")
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(web_server.url + "/")
        page.wait_for_selector("#server-status.live")
        return page

    yield make
    for context in contexts:
        context.close()
    assert not errors, f"errors in the page: {errors}"


@pytest.fixture
def api(web_server):
    with web_server.client() as client:
        yield client
        for status in ("queued", "running", "awaiting_operator"):
            for job in client.get("/api/jobs", params={"status": status}).json()["data"]:
                client.delete(f"/api/jobs/{job['id']}")
