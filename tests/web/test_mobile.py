"""The page on a phone and a tablet by the robot, in real headless Chromium with mobile
emulation (touch): the operator view driving a real-robot stand-in job by taps, the
attention signals of a new prompt, no sideways scrolling at any width, and no serious or
critical accessibility violations (axe-core) on the dashboard, the operator view and the
compare view. Screenshots go to `test-artifacts/`."""

from __future__ import annotations

import pytest
from axe_playwright_python.sync_playwright import Axe

from tests.helpers.server import wait_for_job
from tests.helpers.web import screenshot, tap_to_label

LONG_HORIZON = 20_000
PHONE = {"viewport": {"width": 390, "height": 844}, "is_mobile": True, "has_touch": True}
TABLET = {"viewport": {"width": 768, "height": 1024}, "is_mobile": True, "has_touch": True}
# Records what the page asks of the device: vibrations and tones.
SIGNALS = """
window.__vibrations = [];
navigator.vibrate = (pattern) => { window.__vibrations.push(pattern); return true; };
window.__tones = 0;
const createOscillator = AudioContext.prototype.createOscillator;
AudioContext.prototype.createOscillator = function () {
  window.__tones += 1;
  return createOscillator.call(this);
};
"""


@pytest.fixture
def device_page(new_page):
    """`device_page(path, **context)`: a page of `path` (the token given, `SIGNALS` first)."""

    def make(path: str, **options):
        return new_page(path=path, init_script=SIGNALS, **options)

    return make


def _real_job(api, n: int = 2, **extra) -> str:
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": n, "horizon": LONG_HORIZON,
            "seed": 5, "env_kwargs": {"real": True}, **extra}  # fmt: skip
    return api.post("/api/jobs", json=body).json()["id"]


def _serious(page) -> list[str]:
    violations = Axe().run(page).response["violations"]
    return [
        f"{v['impact']} {v['id']}: {[n['target'] for n in v['nodes']][:3]}"
        for v in violations
        if v["impact"] in ("serious", "critical")
    ]


def _tap_through_episode(page, episode: int, label: str) -> None:
    tap_to_label(page, episode)
    page.locator(f"#operator-buttons button:has-text('{label}')").tap()


def test_the_operator_view_drives_a_real_robot_job_by_taps_on_a_phone(device_page, api):
    job_id = _real_job(api)
    page = device_page("/operator", **PHONE)  # no job in the URL: the one waiting is found
    page.wait_for_url(f"**/operator/{job_id}")
    page.locator("#operator-message:has-text('Ready for episode 0?')").wait_for(timeout=60_000)
    # A touch target (measured in the page: a refresh re-creates the buttons).
    size = page.evaluate(
        "() => { const r = document.querySelector('#operator-buttons button')"
        ".getBoundingClientRect(); return [r.width, r.height]; }"
    )
    assert min(size) >= 48, size
    assert page.title().startswith("(!) Ready for episode 0?")  # the tab says so
    assert page.evaluate("window.__vibrations.length") >= 1
    assert page.locator("#op-episodes").inner_text() == "Episode 1 of 2 · 0 finished"
    page.locator("#viewer-frame").wait_for(state="visible")
    screenshot(page, "operator_view_phone_ready")

    _tap_through_episode(page, 0, "Yes")
    page.locator("#op-episodes:has-text('1 finished')").wait_for(timeout=30_000)
    _tap_through_episode(page, 1, "No")
    page.locator("#op-episodes:has-text('Job completed')").wait_for(timeout=60_000)
    screenshot(page, "operator_view_phone_done")

    job = wait_for_job(api, job_id)
    assert job["stats"]["Num_Episode"] == 2 and job["stats"]["Num_Success"] == 1
    episodes = api.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert [e["verdict"] for e in episodes] == [True, False]
    assert all(e["label_source"] == "operator" for e in episodes)
    assert not page.title().startswith("(!)")  # nothing waits any more


def test_the_operator_is_told_when_the_early_stopping_rule_decides(device_page, api):
    # At level 0.5 three successes in a row decide against 0.5 (M_3 = 2^3 / 4 = 2 = 1/level).
    job_id = _real_job(api, n=6, early_stop={"target": 0.5, "level": 0.5})
    page = device_page(f"/operator/{job_id}", **PHONE)
    for episode in range(3):
        _tap_through_episode(page, episode, "Yes")
    message = page.locator("#operator-message")
    message.locator("text=Decided: above 0.5 after 3 episodes").wait_for(timeout=60_000)
    page.locator("#operator-message:has-text('The job is done.')").wait_for(timeout=30_000)
    assert "3 episodes saved" in message.inner_text()
    screenshot(page, "operator_view_phone_decided")
    job = wait_for_job(api, job_id)
    assert job["status"] == "completed" and job["progress"]["cancelled"] == 3
    assert job["stats"]["Early_Stop"]["decided"] == "above"


def test_a_new_prompt_sounds_unless_the_sound_is_off(device_page, api):
    job_id = _real_job(api, n=1)
    page = device_page(f"/operator/{job_id}", **TABLET)
    page.locator("#operator-message:has-text('Ready for episode 0?')").wait_for(timeout=60_000)
    page.wait_for_function("window.__tones >= 1")  # the tone of the first prompt
    page.locator("#sound-toggle").tap()  # off
    page.locator("#operator-buttons button:has-text('Start')").tap()
    page.locator("#operator-buttons button:has-text('Stop episode')").wait_for(timeout=60_000)
    tones = page.evaluate("window.__tones")
    vibrations = page.evaluate("window.__vibrations.length")
    page.locator("#operator-buttons button:has-text('Stop episode')").tap()
    page.locator("#operator-message:has-text('success?')").wait_for(timeout=60_000)
    page.wait_for_function(f"window.__vibrations.length > {vibrations}")
    assert page.evaluate("window.__tones") == tones  # still vibrates, no tone
    assert page.evaluate("localStorage.getItem('dexdash-sound')") == "off"
    page.locator("#operator-buttons button:has-text('Yes')").tap()
    wait_for_job(api, job_id)


@pytest.mark.parametrize("width", [360, 390, 768, 1280])
def test_no_page_scrolls_sideways_and_axe_finds_nothing_serious(device_page, api, width):
    real = _real_job(api, n=1)
    done = []
    for horizon in (200, 3):
        body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": horizon,
                "seed": 1}  # fmt: skip
        done.append(api.post("/api/jobs", json=body).json()["id"])
    for job_id in done:
        wait_for_job(api, job_id, 120)
    options = {"viewport": {"width": width, "height": 900}, "is_mobile": width < 1000,
               "has_touch": width < 1000}  # fmt: skip

    def check(page, name: str) -> None:
        page.wait_for_timeout(300)  # layout settles after the data arrives
        scroll, inner = page.evaluate("[document.documentElement.scrollWidth, innerWidth]")
        assert scroll <= inner == width, f"{name} at {width} px scrolls sideways: {scroll}"
        assert _serious(page) == [], f"{name} at {width} px"
        screenshot(page, f"{name}_{width}")

    dashboard = device_page(f"/?job={real}", **options)
    dashboard.locator("#operator-message:has-text('Ready for episode 0?')").wait_for(timeout=60_000)
    check(dashboard, "dashboard")
    if width < 1000:  # the operator's panel comes first on a narrow screen
        panel = dashboard.locator("#operator-panel").bounding_box()
        form = dashboard.locator("#new-job").bounding_box()
        assert panel["y"] < form["y"]
    for job_id in done:
        dashboard.locator(f"#jobs-table tr:has-text('{job_id}') input.compare-box").check()
    dashboard.click("#compare-button")
    dashboard.locator("#compare-table tbody tr").nth(1).wait_for()
    check(dashboard, "compare")

    operator = device_page(f"/operator/{real}", **options)
    operator.locator("#operator-message:has-text('Ready for episode 0?')").wait_for(timeout=60_000)
    check(operator, "operator_view")


def test_the_estop_stays_on_a_phones_screen_and_holds_the_robot(device_page, api, tmp_path):
    from tests.helpers.robot import AgentProcess, write_demos

    demos = write_demos(tmp_path / "demos.hdf5", n_demos=1, n_steps=400)
    agent = AgentProcess()
    try:
        body = {"agent": f"replay:{demos}", "robot": agent.address, "n_rollouts": 1, "seed": 0}
        job_id = api.post("/api/jobs", json=body).json()["id"]
        page = device_page(f"/operator/{job_id}", **PHONE)
        page.locator("#operator-message:has-text('Ready for episode 0?')").wait_for(timeout=60_000)
        estop = page.locator("#estop-button")
        for scroll in ("0", "document.body.scrollHeight"):  # top and bottom of the page
            page.evaluate(f"window.scrollTo(0, {scroll})")
            box = estop.bounding_box()
            assert box["height"] >= 48 and box["y"] >= 0 and box["y"] + box["height"] <= 844
        page.locator("#operator-buttons button:has-text('Start')").tap()
        page.locator("#operator-buttons button:has-text('Stop episode')").wait_for(timeout=60_000)
        estop.tap()
        page.locator("#estop-state:has-text('e-stop latched')").wait_for(timeout=20_000)
        assert api.get(f"/api/jobs/{job_id}/robot").json()["estopped"] is True
        screenshot(page, "operator_view_phone_estop")
        page.locator("#operator-message:has-text('success?')").wait_for(timeout=30_000)
        page.locator("#operator-buttons button:has-text('No')").tap()
        assert wait_for_job(api, job_id)["status"] == "completed"
    finally:
        agent.kill()
