"""A small evaluation of the demo policy with episode videos, shared by the trackers' tests,
and W&B kept offline and quiet (its settings are read once per process: one directory for
the whole session)."""

from __future__ import annotations

import pytest

from dexdash.rollout.evaluate import evaluate


@pytest.fixture(scope="session", autouse=True)
def wandb_dir(tmp_path_factory):
    """Where W&B's offline runs are written."""
    directory = tmp_path_factory.mktemp("wandb")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("WANDB_MODE", "offline")
        patch.setenv("WANDB_DIR", str(directory))
        patch.setenv("WANDB_SILENT", "true")
        patch.setenv("WANDB_DISABLE_GIT", "true")
        yield directory


def small_eval(tmp_path, **options):
    """Three demo episodes of 30 steps, each with a 64x64 video."""
    return evaluate(
        "demo",
        n_rollouts=3,
        horizon=30,
        seed=0,
        per_episode_video=tmp_path / "videos",
        camera_height=64,
        camera_width=64,
        video_skip=2,
        workers=1,
        progress=False,
        **options,
    )
