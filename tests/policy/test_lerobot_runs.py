"""LeRobot policies in every way dexdash runs an agent: one episode at a time, batched
(`batch_size`), over worker processes (`--workers 2`) and behind `dexdash serve-policy`;
seeded episodes act alike in all of them (a diffusion row's noise comes from its episode's
seed)."""

from __future__ import annotations

import numpy as np
import pytest

from dexdash.io.hdf5 import DatasetReader
from dexdash.rollout.evaluate import evaluate
from tests.helpers.lerobot import policy_dir

N, SEED, HORIZON = 3, 7, 6


def _actions(path):
    with DatasetReader(path) as reader:
        return [reader.episode(f"demo_{i}", obs_keys=[]).actions for i in range(N)]


def _run(agent, path, **options):
    common = {"env": "lift_box", "n_rollouts": N, "seed": SEED, "horizon": HORIZON}
    result = evaluate(agent=str(agent), dataset_path=path, progress=False, **common, **options)
    assert result.stats["Exception_Rate"] == 0.0, result.stats
    return _actions(path)


@pytest.mark.parametrize("case", ["diffusion_image", "act"])
def test_batched_and_pooled_runs_act_as_one_episode_at_a_time(case, tmp_path):
    agent = policy_dir(case, tmp_path)
    alone = _run(agent, tmp_path / "alone.hdf5", batch_size=1)
    for name, options in (("batched", {"batch_size": N}), ("pooled", {"workers": 2})):
        for a, b in zip(_run(agent, tmp_path / f"{name}.hdf5", **options), alone, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-5, err_msg=name)


def test_serve_policy_serves_a_lerobot_policy(tmp_path):
    pytest.importorskip("openpi_client")
    from tests.helpers.policy_server import ServePolicyProcess

    agent = policy_dir("diffusion_image", tmp_path)
    server = ServePolicyProcess("--agent", str(agent), "--device", "cpu")
    try:
        served = _run(server.url, tmp_path / "ws.hdf5", batch_size=N)
    finally:
        server.stop()
    for a, b in zip(served, _run(agent, tmp_path / "direct.hdf5", batch_size=1), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)
