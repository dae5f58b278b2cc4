"""What the policy sees, on the dashboard in real headless Chromium against the real server:
a real-robot stand-in episode whose env renders a camera and a point cloud shows its live
camera image (refreshed while it runs) and its cloud in the viewer's scene; once finished,
its recorded images with a step slider; at phone width too. Screenshots: vision_live,
vision_viewer_cloud, vision_recorded, vision_phone (test-artifacts/)."""

from __future__ import annotations

import imageio.v3 as iio

from tests.helpers.server import wait_for_job
from tests.helpers.waiting import wait_for
from tests.helpers.web import ARTIFACTS, screenshot

LONG_HORIZON = 20_000
VISION = {"camera_names": ["agentview"], "pointcloud": True, "camera_height": 96,
          "camera_width": 96}  # fmt: skip

_STEP_SHOWN = """() => {
  const cap = document.querySelector('#vision-images figcaption .vision-step-of');
  const img = document.querySelector('#vision-images img');
  return cap && img && img.complete && img.naturalWidth > 0 ? cap.textContent : null;
}"""


def _step_shown(page) -> int | None:
    text = page.evaluate(_STEP_SHOWN)
    return int(text.split()[-1]) if text else None


def _start(page, api, job_id: str) -> None:
    """Answer the operator's start prompt (an answer sent before it was asked is not kept)."""

    def running() -> bool:
        if page.locator("#operator-buttons button:has-text('Stop episode')").count():
            return True
        api.post(f"/api/jobs/{job_id}/operator", json={"action": "ready"})
        return False

    wait_for(running, 60, "the episode to start")


def test_the_episode_page_shows_what_the_policy_sees(new_page, api, browser):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": LONG_HORIZON,
            "dataset_obs": True, "env_kwargs": {"real": True, **VISION}}  # fmt: skip
    job_id = api.post("/api/jobs", json=body).json()["id"]
    api.post(f"/api/jobs/{job_id}/operator", json={"action": "ready"})
    page = new_page()
    page.locator(f"#jobs-table tr[data-job='{job_id}']").click()
    page.locator("#operator-panel").wait_for()
    _start(page, api, job_id)

    # Live: the camera image appears and is refreshed while the episode runs.
    page.locator("#vision-box").wait_for(timeout=30_000)
    first = wait_for(lambda: _step_shown(page), 30, "the first live camera image")
    later = wait_for(lambda: (s := _step_shown(page)) and s > first and s, 30, "a newer image")
    assert later > first
    assert page.text_content("#vision-state") == "live"
    assert page.locator("#vision-step-row").is_hidden()
    img = page.locator("#vision-images img")
    assert img.get_attribute("alt").startswith("agentview camera: the image the policy saw at step")
    # The element gets its alt text at once; its pixels arrive when the image has loaded. A
    # live image is replaced by the next frame's, which has no pixels until it loads: the
    # width is read in the same check that saw it loaded.
    loaded_width = page.wait_for_function(
        "document.querySelector('#vision-images img').naturalWidth || null", timeout=30_000
    )
    assert loaded_width.json_value() == 96
    assert "point cloud (1024 points)" in page.text_content("#vision-note")
    page.wait_for_timeout(3000)  # the scene in the frame, for the screenshot
    screenshot(page, "vision_live")

    # The viewer's own page shows the scene with the policy's point cloud in it.
    viewer = api.get("/api/viewer").json()
    scene = browser.new_page(viewport={"width": 960, "height": 640})
    try:
        scene.goto(f"http://127.0.0.1:{viewer['port']}/")
        scene.get_by_text("point cloud:").first.wait_for(timeout=60_000)
        scene.wait_for_timeout(2500)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shot = ARTIFACTS / "vision_viewer_cloud.png"
        scene.screenshot(path=str(shot))
        overlay = scene.get_by_text("point cloud:").first.inner_text()
    finally:
        scene.close()
    assert "1024 of 1024 points" in overlay
    assert iio.imread(shot)[100:540, 150:800, :3].std() > 20  # a drawn scene, not blank

    # Finished: the recorded images, any step by the slider.
    page.click("#operator-buttons button:has-text('Stop episode')")
    page.locator("#operator-panel >> text=success?").wait_for(timeout=30_000)
    page.click("#operator-buttons button:has-text('No')")
    wait_for_job(api, job_id, 60)
    page.locator("#vision-step-row").wait_for(timeout=30_000)
    assert page.text_content("#vision-state") == "recorded"
    steps = api.get(f"/api/jobs/{job_id}/episodes/0/observations").json()["recorded_steps"]
    assert page.get_attribute("#vision-step", "max") == str(steps - 1)
    page.locator("#vision-step").fill(str(steps - 1))
    wait_for(lambda: _step_shown(page) == steps - 1, 20, "the last recorded step's image")
    assert page.text_content("#vision-step-value") == f"{steps - 1} of {steps}"
    assert page.evaluate("document.querySelector('#vision-step').labels[0].textContent") == "Step"
    screenshot(page, "vision_recorded")


def test_the_images_fit_a_phone(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 20,
            "dataset_obs": True, "env_kwargs": VISION}  # fmt: skip
    job_id = api.post("/api/jobs", json=body).json()["id"]
    wait_for_job(api, job_id, 60)
    page = new_page(width=390, height=844, is_mobile=True, has_touch=True, path=f"/?job={job_id}")
    page.locator("#vision-step-row").wait_for(timeout=30_000)
    wait_for(lambda: _step_shown(page) == 0, 20, "the first recorded image")
    box = page.locator("#vision-images img").bounding_box()
    assert box is not None and 100 <= box["width"] <= 390
    assert page.evaluate("document.documentElement.scrollWidth") <= 390
    page.locator("#vision-box").scroll_into_view_if_needed()
    screenshot(page, "vision_phone")


def test_a_low_dim_job_shows_no_images(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 5}
    job_id = api.post("/api/jobs", json=body).json()["id"]
    wait_for_job(api, job_id, 60)
    page = new_page(path=f"/?job={job_id}")
    page.locator("#episodes-table tr[data-index='0']").wait_for()
    assert page.locator("#vision-box").is_hidden()
    assert page.locator("#episodes-table button:has-text('images')").count() == 0
