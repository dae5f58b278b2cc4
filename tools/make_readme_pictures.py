"""Screenshot the dashboard and the live viewer for the README: `docs/images/dashboard.png`
(the bundled demo's 10 episodes on lift_box, the embedded 3D scene replaying episode 1 and
that episode's video) and `docs/images/viewer.png` (the viewer's own page replaying it).

Run from the repository root (needs Chromium at /usr/bin/chromium and Playwright):
`MUJOCO_GL=egl python tools/make_readme_pictures.py`. It serves a fresh runs directory
on free ports and runs the job there (a few minutes on a laptop's CPU).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from playwright.sync_api import Page, sync_playwright

OUT = Path("docs/images")
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
JOB = {"agent": "demo", "n_rollouts": 10, "seed": 0, "horizon": 200, "video": True}
EPISODE = 1  # the episode shown
VIDEO_AT_S = 1.5  # the frame of its video shown: both hands on the box
TIMEOUT_MS = 300_000
REPLAY_S = 8.0  # a replay plays at 20 Hz and stops on its last state: the box held up


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait(what: str, ready, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not ready():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(1)


def _close_webgl_notice(page: Page, frame_selector: str | None = None) -> None:
    """viser's notice that WebGL runs in software covers the scene: closed if shown."""
    scope = page.frame_locator(frame_selector) if frame_selector else page
    close = scope.locator(".mantine-Notification-closeButton")
    if close.count():
        close.first.click()


def run_job(client: httpx.Client) -> str:
    job_id = client.post("/api/jobs", json=JOB).raise_for_status().json()["id"]

    def done() -> bool:
        status = client.get(f"/api/jobs/{job_id}").json()["status"]
        if status in ("failed", "cancelled"):
            raise RuntimeError(f"the job {job_id} ended {status}")
        return status == "completed"

    _wait("the demo job", done, 1800)
    return job_id


def shoot_dashboard(page: Page, url: str, job_id: str, path: Path) -> None:
    page.goto(url)
    page.locator(f"#jobs-table tr[data-job='{job_id}']").click()
    page.wait_for_selector("#detail-status.completed")
    row = page.locator(f"#episodes-table tr[data-index='{EPISODE}']")
    row.locator("button:has-text('video')").dispatch_event("click")
    page.wait_for_function("() => document.querySelector('#video-player').readyState >= 2")
    page.evaluate(
        "t => { const v = document.querySelector('#video-player'); v.pause(); v.currentTime = t; }",
        VIDEO_AT_S,
    )
    row.locator("button:has-text('replay')").dispatch_event("click")
    page.locator(f"#viewer-showing >> text=replay · episode {EPISODE}").wait_for()
    page.wait_for_timeout(REPLAY_S * 1000)
    _close_webgl_notice(page, "#viewer-frame")
    page.wait_for_timeout(2000)  # let the software renderer catch up
    page.screenshot(path=str(path), full_page=True)


def shoot_viewer(page: Page, url: str, path: Path) -> None:
    """The viewer's page, which replays the episode the dashboard last chose."""
    page.goto(url)
    page.get_by_text("Replay").first.wait_for()
    page.wait_for_timeout(REPLAY_S * 1000)
    _close_webgl_notice(page)
    page.wait_for_timeout(2000)
    page.screenshot(path=str(path))


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    port, viser_port = _free_port(), _free_port()
    env = {**os.environ, "MUJOCO_GL": "egl"}
    env.pop("DEXDASH_TOKEN", None)
    with tempfile.TemporaryDirectory() as runs:
        server = subprocess.Popen(
            [sys.executable, "-m", "dexdash", "serve", "--port", str(port), "--workers", "2",
             "--runs_dir", runs, "--viser_port", str(viser_port)],
            env=env,
        )  # fmt: skip
        url = f"http://127.0.0.1:{port}"
        try:
            with httpx.Client(base_url=url, timeout=30) as client:

                def healthy() -> bool:
                    try:
                        return client.get("/api/health").status_code == 200
                    except httpx.HTTPError:
                        return False

                _wait("the server", healthy, 600)
                job_id = run_job(client)
            with sync_playwright() as p:
                browser = p.chromium.launch(
                    executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS
                )
                context = browser.new_context(viewport={"width": 1440, "height": 1000})
                # Software WebGL is slow: a busy machine takes minutes for a screenshot.
                context.set_default_timeout(TIMEOUT_MS)
                page = context.new_page()
                shoot_dashboard(page, url, job_id, OUT / "dashboard.png")
                page.set_viewport_size({"width": 1200, "height": 800})
                shoot_viewer(page, f"http://127.0.0.1:{viser_port}/", OUT / "viewer.png")
                browser.close()
        finally:
            server.terminate()
            server.wait(120)
    print(OUT / "dashboard.png", OUT / "viewer.png")


if __name__ == "__main__":
    main()
