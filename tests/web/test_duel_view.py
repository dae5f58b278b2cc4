"""The duel view on a phone, by taps: per pair, start policy 1 from the pair's start, stop
it, label it with the panel of label.js (a tag, progress), the same for policy 2, then the
preference. Until the duel ends the page names no agent; then its result does. Screenshots
at phone width go to `test-artifacts/`."""

from __future__ import annotations

from tests.helpers.web import screenshot

PHONE = {"viewport": {"width": 390, "height": 844}, "is_mobile": True, "has_touch": True}
LONG_HORIZON = 20_000
AGENTS = ("expert", "demo_packaging")


def _names_no_agent(page) -> None:
    text = page.locator("body").inner_text() + page.title()
    assert not any(name in text for name in ("expert", "demo")), text


def _tap(page, text: str) -> None:
    button = page.locator(f"#operator-buttons button:has-text('{text}')")
    button.wait_for(timeout=60_000)
    button.tap()


def test_a_duel_is_run_blind_by_taps_on_a_phone(quiet_page, api):
    body = {"agents": list(AGENTS), "env": "packaging", "n_pairs": 1, "horizon": LONG_HORIZON,
            "seed": 11, "env_kwargs": {"real": True}}  # fmt: skip
    reply = api.post("/api/duels", json=body)
    assert reply.status_code == 201, reply.text
    duel_id = reply.json()["id"]
    page = quiet_page("/duel", **PHONE)  # no duel in the URL: the one running is found
    page.wait_for_url(f"**/duel/{duel_id}")
    page.locator("#operator-name").fill("ana")

    for policy, verdict in ((1, "Yes"), (2, "No")):
        page.locator(f"#operator-message:has-text('then start policy {policy}')").wait_for(
            timeout=60_000
        )
        if policy == 1:
            screenshot(page, "duel_view_phone_reset")
        _names_no_agent(page)
        _tap(page, f"Start policy {policy}")
        _tap(page, f"Stop policy {policy}")
        page.locator(f"#operator-message:has-text('policy {policy} has ended')").wait_for(
            timeout=60_000
        )
        if policy == 2:
            page.locator(".tag-chip:has-text('lid not closed')").tap()
            page.locator(".label-progress").fill("40")
            page.locator(".label-note").fill("slid off")
            screenshot(page, "duel_view_phone_label")
        _names_no_agent(page)
        _tap(page, verdict)

    page.locator("#operator-message:has-text('which policy did better')").wait_for(timeout=60_000)
    page.locator("#duel-pairs td:has-text('progress 40')").wait_for(timeout=30_000)
    size = page.evaluate(
        "() => { const r = document.querySelector('#operator-buttons button')"
        ".getBoundingClientRect(); return [r.width, r.height]; }"
    )
    assert min(size) >= 48, size
    screenshot(page, "duel_view_phone_preference")
    _names_no_agent(page)
    _tap(page, "Policy 1")

    page.locator("#duel-result .duel-agent").first.wait_for(timeout=60_000)
    page.locator("#operator-message:has-text('The duel has ended')").wait_for(timeout=30_000)
    assert page.locator("#duel-result .duel-agent").all_inner_texts() == list(AGENTS)
    assert "sign test" in page.locator("#duel-result").inner_text()
    assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
    screenshot(page, "duel_view_phone_result")

    duel = api.get(f"/api/duels/{duel_id}").json()
    (pair,) = duel["pairs"]
    assert pair["preference"] == "1" and pair["preference_by"] == "ana"
    assert [s["success"] for s in pair["sides"]] == [True, False]
    assert pair["sides"][1]["tags"] == ["lid not closed"] and pair["sides"][1]["progress"] == 40
