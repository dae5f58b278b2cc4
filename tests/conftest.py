"""Test setup shared by the whole suite: the GL backend, and one headless browser."""

import os
from pathlib import Path

import pytest

# MuJoCo picks its GL backend when first imported: headless EGL unless the caller chose.
os.environ.setdefault("MUJOCO_GL", "egl")

# Real headless Chromium (`apt-get install -y chromium`, as .ci/run does), driven by
# Playwright; its own browser download is not used. Software WebGL: no GPU here.
CHROMIUM = os.environ.get("DEXDASH_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


@pytest.fixture(scope="session")
def browser():
    """One browser for the session: Playwright's sync API allows one driver per thread."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).is_file():
        pytest.fail(f"no browser at {CHROMIUM}: apt-get install -y chromium (see .ci/run)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield browser
        browser.close()
