"""Helpers of the dashboard tests."""

from __future__ import annotations

import os
from pathlib import Path

ARTIFACTS = Path(
    os.environ.get("DEXDASH_TEST_ARTIFACTS", Path(__file__).resolve().parents[2] / "test-artifacts")
)


def screenshot(page, name: str) -> Path:
    """Save a full-page screenshot as a test artifact (look at them)."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


def tap_to_label(page, episode: int) -> None:
    """On the operator panel: tap Start for `episode`, then Stop, and wait for its label
    prompt."""
    page.locator(f"#operator-message:has-text('Ready for episode {episode}?')").wait_for(
        timeout=60_000
    )
    page.locator("#operator-buttons button:has-text('Start')").tap()
    stop = page.locator("#operator-buttons button:has-text('Stop episode')")
    stop.wait_for(timeout=60_000)
    stop.tap()
    page.locator(f"#operator-message:has-text('Episode {episode} has ended: success?')").wait_for(
        timeout=60_000
    )
