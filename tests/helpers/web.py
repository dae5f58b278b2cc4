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
