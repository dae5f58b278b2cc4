"""Fixtures of the dashboard tests: pages of real headless Chromium (the session's `browser`)
on the suite's shared server (`server`, tests/conftest.py). Screenshots of the main views are
saved under `test-artifacts/` (or `$DEXDASH_TEST_ARTIFACTS`)."""

from __future__ import annotations

import pytest

from tests.conftest import cancel_active_jobs
from tests.helpers.server import TOKEN


@pytest.fixture
def new_page(browser, server):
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
        page.goto(server.url + "/")
        page.wait_for_selector("#server-status.live")
        return page

    yield make
    for context in contexts:
        context.close()
    assert not errors, f"errors in the page: {errors}"


@pytest.fixture
def api(server):
    with server.client() as client:
        yield client
        cancel_active_jobs(client)
