"""Fixtures of the dashboard tests: pages of real headless Chromium (the session's `browser`)
on the suite's shared server (`server`, tests/conftest.py). Screenshots of the main views are
saved under `test-artifacts/` (or `$DEXDASH_TEST_ARTIFACTS`)."""

from __future__ import annotations

import pytest

from tests.conftest import cancel_active_jobs
from tests.helpers.server import TOKEN


@pytest.fixture
def new_page(browser, server):
    """`new_page(token=TOKEN, width=1400, height=950, path="/", init_script=None,
    blocked=(), **context)`: a page of the dashboard (or of `path`) in a fresh browser
    context (its own storage, `context` options such as a phone's `is_mobile` and
    `has_touch`), with the token already given unless `token=None`, `init_script` run first
    and requests to the URL patterns `blocked` refused. Page errors fail the test."""
    contexts = []
    errors: list[str] = []

    def make(
        token: str | None = TOKEN,
        width: int = 1400,
        height: int = 950,
        path: str = "/",
        init_script: str | None = None,
        blocked: tuple[str, ...] | list[str] = (),
        **options,
    ):
        options.setdefault("viewport", {"width": width, "height": height})
        context = browser.new_context(**options)
        if token is not None:
            context.add_init_script(f"localStorage.setItem('dexdash-token', {token!r})")
        if init_script is not None:
            context.add_init_script(init_script)
        for pattern in blocked:
            context.route(pattern, lambda route: route.fulfill(content_type="text/html", body=""))
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(server.url + path)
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


@pytest.fixture
def quiet_page(new_page, api):
    """`quiet_page(path, **context)`: `new_page` with the live 3D viewer's frame left empty:
    the taps here are on the label, and a software-rendered scene on a loaded machine only
    delays them."""
    viewer = api.get("/api/viewer").json()
    blocked = [f"**://*:{viewer['port']}/**"] if viewer.get("enabled") else []
    return lambda path, **options: new_page(path=path, blocked=blocked, **options)
