"""Screenshot the live viewer for the docs: `docs/images/tasks/<task>_viewer.png`, the
viser page in headless Chromium while the task's scripted expert (seed 0) plays an episode
published as a worker publishes one.

Run from the repository root (needs Chromium at /usr/bin/chromium and Playwright):
`MUJOCO_GL=egl python tools/make_viewer_pictures.py [TASK ...]` (every task by default).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import Page, sync_playwright

from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.tasks import make_expert, task_names
from dexdash.viz import EpisodeFeed, Viewer

OUT = Path("docs/images/tasks")
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
SHOT_AT = 0.6  # of the expert's steps to success: the task half done


def _steps_to_success(task: str) -> int:
    env = BimanualEnv(task, seed=0)
    expert = make_expert(env)
    obs = env.reset()
    expert.start_episode()
    for step in range(env.task.default_horizon):
        obs, _, done, _ = env.step(expert(obs))
        if done:
            return step + 1
    return env.task.default_horizon


def shoot(task: str, viewer: Viewer, page: Page, path: Path) -> None:
    """Play the expert's episode up to `SHOT_AT` of its length, at 30 Hz, then screenshot."""
    steps = int(_steps_to_success(task) * SHOT_AT)
    env = BimanualEnv(task, seed=0)
    expert = make_expert(env)
    feed = EpisodeFeed(viewer.channel_address, worker="w0", max_hz=30.0)
    with feed.episode(env, job_id=task, episode_index=0) as hook:
        obs = env.reset()
        hook.after_reset(env)
        expert.start_episode()
        page.goto(viewer.url)
        page.get_by_text("job").first.wait_for(timeout=120_000)
        for step in range(steps):
            obs, reward, _, info = env.step(expert(obs))
            hook.after_step(env, step, reward, info)
            time.sleep(1 / 30)
        # viser's notice that WebGL runs in software covers the scene: closed if shown.
        close = page.locator(".mantine-Notification-closeButton")
        if close.count():
            close.first.click()
        page.wait_for_timeout(2000)  # let the software renderer catch up
        page.screenshot(path=str(path))
    env.close()


def main(tasks: list[str]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    with (
        tempfile.TemporaryDirectory() as runs,
        Viewer(port=0, runs_dir=Path(runs)) as viewer,
        sync_playwright() as p,
    ):
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        for task in tasks or task_names():
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            path = OUT / f"{task}_viewer.png"
            shoot(task, viewer, page, path)
            page.close()
            print(path)
        browser.close()


if __name__ == "__main__":
    main(sys.argv[1:])
