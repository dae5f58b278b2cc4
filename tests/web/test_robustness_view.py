"""A robustness run from the dashboard's form, in real headless Chromium: its view's table and
per-factor plots (intervals and the control's line), and the job view naming the
perturbation."""

from __future__ import annotations

from tests.helpers.server import wait_for_job
from tests.helpers.web import screenshot
from tests.web.test_dashboard import _fill_form


def test_a_robustness_run_from_the_form_shows_its_table_and_plots(new_page, api):
    page = new_page(height=1300)
    _fill_form(page, episodes=3, horizon=60, seed=9)
    page.check("#robustness-mode")
    assert page.text_content("#submit-job") == "Queue robustness run"
    assert page.locator("#factors-row").is_visible()
    page.uncheck("#robustness-mode")
    assert page.text_content("#submit-job") == "Queue job"
    assert not page.locator("#factors-row").is_visible()
    page.check("#robustness-mode")
    # A bad factor is said beside the form, and nothing is stored.
    before = api.get("/api/robustness").json()["count"]
    page.fill("#factors-input", "gravity=2")
    page.click("#submit-job")
    page.locator(".field-error:has-text(\"unknown factor 'gravity'\")").wait_for()
    assert api.get("/api/robustness").json()["count"] == before

    page.fill("#factors-input", "friction_scale=0.2,0.5 distractors=2")
    page.click("#submit-job")
    page.locator("#robustness-view").wait_for()
    run = api.get("/api/robustness", params={"limit": 1}).json()["data"][0]
    assert page.text_content("#robustness-id") == run["id"]
    for job_id in [run["control"]["job_id"], *(r["job_id"] for r in run["rows"])]:
        wait_for_job(api, job_id, 240)
    page.locator("#robustness-status:text-is('completed')").wait_for(timeout=30_000)
    rows = page.locator("#robustness-rows tbody tr")
    assert rows.count() == 4
    assert rows.nth(0).locator("td").first.text_content() == "control"
    levels = [rows.nth(i).locator("td").nth(1).text_content() for i in (1, 2, 3)]
    assert levels == ["0.2", "0.5", "2"]
    assert "Holm-corrected" in page.text_content("#robustness-summary")
    figures = page.locator("#robustness-plots figure")
    assert figures.count() == 2  # one per factor
    friction = page.locator("#robustness-plots [data-factor='friction_scale'] svg")
    assert friction.locator(".whisker, line, path").count() > 0
    assert friction.locator("line.ref").count() == 1  # the control's rate
    assert "control" in friction.locator("text.ref-label").text_content()
    screenshot(page, "robustness")

    # The job of a level names its perturbation.
    page.locator(f"#robustness-rows button:has-text('{run['rows'][0]['job_id']}')").click()
    page.locator("#job-detail").wait_for()
    assert "perturbation friction_scale=0.2" in page.text_content("#detail-spec")
    screenshot(page, "robustness_job")
