"""The dashboard of a private server (`--private`) in real headless Chromium: the page asks
for the token once, then works (jobs, their episodes, the event stream), and keeps it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from dexdash.api.deps import TOKEN_COOKIE
from tests.helpers.server import (
    TOKEN,
    RunningServer,
    private_settings,
    start_server,
    wait_for_job,
)
from tests.helpers.web import screenshot


@pytest.fixture(scope="module")
def private(tmp_path_factory) -> Iterator[RunningServer]:
    running = start_server(private_settings(tmp_path_factory.mktemp("private-web-runs")))
    yield running
    running.stop()


def test_the_private_dashboard_asks_for_the_token_once_then_works(browser, private):
    with private.client() as client:
        body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 20, "seed": 1}
        job_id = client.post("/api/jobs", json=body).json()["id"]
        wait_for_job(client, job_id, timeout_s=120)
    context = browser.new_context(viewport={"width": 1400, "height": 950})
    errors: list[str] = []
    try:
        page = context.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(private.url)
        page.locator("#token-dialog").wait_for()
        assert page.locator("#jobs-table tr[data-job]").count() == 0  # nothing read yet
        screenshot(page, "private-token-asked")
        page.fill("#token-input", TOKEN)
        page.click("#token-ok")
        page.wait_for_selector("#server-status.live", timeout=60_000)  # the stream opened
        row = page.locator(f"#jobs-table tr[data-job='{job_id}']")
        row.wait_for()
        row.click()
        page.wait_for_selector("#detail-status.completed", timeout=30_000)
        page.locator("#episodes-table tbody tr").nth(1).wait_for()
        screenshot(page, "private-dashboard")
        assert page.evaluate("localStorage.getItem('dexdash-token')") == TOKEN
        assert any(c["name"] == TOKEN_COOKIE for c in context.cookies())
        page.reload()  # kept in the browser: not asked again
        page.wait_for_selector("#server-status.live", timeout=60_000)
        page.locator(f"#jobs-table tr[data-job='{job_id}']").wait_for()
        assert not page.locator("#token-dialog").is_visible()
    finally:
        context.close()
    assert not errors, f"errors in the page: {errors}"
