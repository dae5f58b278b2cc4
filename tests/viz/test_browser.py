"""The viewer in a real (headless) browser: viser's own page connects and draws the scene
(the session's `browser`, tests/conftest.py)."""

from __future__ import annotations

import time

import imageio.v3 as iio

from tests.helpers.viz import Driven


def test_a_browser_shows_the_running_episode(viewer, browser, tmp_path):
    driven = Driven("lift_box", viewer.channel_address, "w0", max_hz=30.0)
    shot = tmp_path / "viewer.png"
    with driven.episode("jobW", 1):
        page = browser.new_page(viewport={"width": 960, "height": 600})
        try:
            page.goto(viewer.url)
            page.get_by_text("job").first.wait_for(timeout=60_000)  # the overlay arrived
            drawn = viewer.frames_drawn
            deadline = time.monotonic() + 60
            while viewer.frames_drawn < drawn + 10 and time.monotonic() < deadline:
                driven.step()
                time.sleep(0.02)
            assert viewer.status().clients == 1
            assert viewer.frames_drawn >= drawn + 10
            page.wait_for_timeout(1000)  # let the software renderer catch up
            page.screenshot(path=str(shot))
            overlay = page.get_by_text("worker").first.inner_text()
        finally:
            page.close()
    assert "jobW" in overlay and "episode 1" in overlay
    image = iio.imread(shot)[..., :3].astype(float)
    # The scene's middle (table, arms, box) is drawn: far from a blank page.
    middle = image[200:500, 250:700]
    assert middle.std() > 20
    driven.close()
