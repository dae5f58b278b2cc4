"""A label that says more, given by taps on a phone: the operator names themself once,
taps failure tags and No; the next episode is labelled Yes in one tap. The job view shows
the failure-tag breakdown. Screenshots at phone width go to `test-artifacts/`."""

from __future__ import annotations

from tests.helpers.server import wait_for_job
from tests.helpers.web import screenshot, tap_to_label

PHONE = {"viewport": {"width": 390, "height": 844}, "is_mobile": True, "has_touch": True}
LONG_HORIZON = 20_000


def test_tags_progress_and_a_note_are_given_by_taps_on_a_phone(quiet_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": LONG_HORIZON,
            "seed": 6, "env_kwargs": {"real": True}}  # fmt: skip
    job_id = api.post("/api/jobs", json=body).json()["id"]
    page = quiet_page(f"/operator/{job_id}", **PHONE)
    page.locator("#operator-name").fill("ana")  # once per browser

    tap_to_label(page, 0)
    chips = page.locator("#operator-label .tag-chip")
    assert chips.count() == 5  # lift_box's taxonomy
    page.locator(".tag-chip:has-text('missed grasp')").tap()
    page.locator(".tag-chip:has-text('timeout')").tap()
    page.locator(".tag-chip:has-text('timeout')").tap()  # a second tap takes it back
    page.locator(".tag-chip:has-text('collision')").tap()
    page.locator(".tag-other").fill("wrist cable caught")
    page.locator(".tag-other").press("Enter")
    page.locator(".label-progress").fill("30")
    page.locator(".label-note").fill("grasped the edge")
    assert page.locator(".tag-chip[aria-pressed='true']").count() == 3
    screenshot(page, "operator_view_phone_label_tags")
    page.locator("#operator-buttons button:has-text('No')").tap()

    tap_to_label(page, 1)
    assert page.locator(".tag-chip[aria-pressed='true']").count() == 0  # a fresh label
    page.locator("#operator-buttons button:has-text('Yes')").tap()  # one tap, nothing else
    page.locator("#op-episodes:has-text('Job completed')").wait_for(timeout=60_000)
    page.locator("#detail-tags:has-text('missed grasp')").wait_for(timeout=30_000)
    screenshot(page, "operator_view_phone_tag_breakdown")

    job = wait_for_job(api, job_id)
    assert job["stats"]["Failure_Tags"]["counts"] == {
        "collision": 1, "missed grasp": 1, "wrist cable caught": 1,
    }  # fmt: skip
    failed, won = api.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    label = failed["label_history"][-1]
    assert label["by"] == "ana" and label["label"] is False
    assert label["tags"] == ["missed grasp", "collision", "wrist cable caught"]
    assert label["progress"] == 30 and label["note"] == "grasped the edge"
    assert won["verdict"] is True and won["label_history"][-1]["by"] == "ana"
    assert won["label_history"][-1]["tags"] == [] and won["label_history"][-1]["progress"] is None
    assert page.evaluate("localStorage.getItem('dexdash-operator')") == "ana"

    # The dashboard's job view shows the breakdown and the label's details.
    dash = quiet_page("/", viewport={"width": 1400, "height": 950})
    dash.locator(f"#jobs-table tr[data-job='{job_id}']").click()
    dash.locator("#detail-tags:has-text('wrist cable caught')").wait_for(timeout=30_000)
    dash.locator("#episodes-table .label-details:has-text('progress 30')").wait_for()
