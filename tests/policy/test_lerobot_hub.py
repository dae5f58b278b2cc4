"""`hf://<owner>/<repo>[@<rev>]`: a LeRobot policy repository read from the local Hugging Face
cache only, here a temporary `HF_HUB_CACHE` written in the cache's own layout
(`tests.helpers.lerobot.cache_policy`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dexdash.cli import main
from dexdash.errors import CheckpointError
from dexdash.policy.agents.loader import load_agent, policy_from_checkpoint, read_agent_info
from dexdash.policy.agents.ref import AgentRef
from tests.helpers.lerobot import POLICIES, cache_policy

COMMIT = "0123456789abcdef0123456789abcdef01234567"
OTHER = "fedcba9876543210fedcba9876543210fedcba98"


@pytest.fixture
def hub_cache(tmp_path, monkeypatch):
    cache = tmp_path / "hub"
    cache_policy(cache, "lab/act_lift", POLICIES / "act", commit=COMMIT, refs=["main"])
    cache_policy(cache, "lab/act_lift", POLICIES / "act_ensemble", commit=OTHER, refs=["v2"])
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    return cache


def test_a_cached_repository_is_the_agent(hub_cache, tmp_path):
    assert AgentRef.parse("hf://lab/act_lift").kind == "hf_repo"
    assert AgentRef.parse("hf://lab/act_lift@v2").kind == "hf_repo"
    assert AgentRef.parse("hf://lab/act_lift/model.pth").kind == "hf"  # a file of the Hub
    info = read_agent_info("hf://lab/act_lift")
    assert info.algo_name == "lerobot_act" and info.source == "hf://lab/act_lift"
    assert info.path == hub_cache / "models--lab--act_lift" / "snapshots" / COMMIT
    for spec, case in (("hf://lab/act_lift@v2", "act_ensemble"), (f"hf://lab/act_lift@{OTHER}",
                       "act_ensemble"), (f"hf://lab/act_lift@{COMMIT}", "act")):  # fmt: skip
        policy, _ = load_agent(spec, device="cpu")
        direct, _ = policy_from_checkpoint(POLICIES / case, device="cpu")
        assert json.loads((POLICIES / case / "config.json").read_text()) == policy.config
        obs = {"robot0_eef_pos": np.zeros(6), "robot0_eef_quat": np.tile([1.0, 0, 0, 0], 2),
               "robot0_eef_hand": np.zeros(32), "object_pos": np.zeros(3),
               "object_quat": np.array([1.0, 0, 0, 0])}  # fmt: skip
        np.testing.assert_array_equal(policy(obs), direct(obs))
    stats = tmp_path / "stats.json"
    argv = ["eval", "--agent", "hf://lab/act_lift", "--env", "lift_box", "--n_rollouts", "1",
            "--horizon", "4", "--no_progress", "--json_path", str(stats)]  # fmt: skip
    assert main(argv) == 0
    assert json.loads(stats.read_text())["Exception_Rate"] == 0.0


def test_a_repository_not_in_the_cache_is_refused_with_how_to_fill_it(hub_cache, monkeypatch):
    with pytest.raises(CheckpointError) as refused:
        read_agent_info("hf://lab/diffusion_lift@v1")
    message = str(refused.value)
    assert f"not in the local Hugging Face cache {hub_cache}" in message
    assert "`hf download lab/diffusion_lift --revision v1`" in message
    with pytest.raises(CheckpointError, match="lab/act_lift at v9 is not in the local"):
        read_agent_info("hf://lab/act_lift@v9")
    monkeypatch.setenv("HF_HUB_CACHE", str(hub_cache / "absent"))
    with pytest.raises(CheckpointError, match=f"cache {hub_cache / 'absent'}"):
        read_agent_info("hf://lab/act_lift")
    with pytest.raises(CheckpointError, match=r"expected hf://<owner>/<repo>\[@<revision>\]"):
        read_agent_info("hf://lab/act_lift@")
    with pytest.raises(CheckpointError, match=r"'\.\.' is not a Hub name"):
        read_agent_info("hf://../..")
