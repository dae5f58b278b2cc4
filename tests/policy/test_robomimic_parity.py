"""robomimic's own checkpoints act in dexdash as in robomimic.

Each folder under tests/fixtures/robomimic holds a checkpoint written by robomimic's
`train.py`, the observations it was run on and the actions robomimic's `RolloutPolicy`
returned (seeded per episode), made by `make_robomimic_fixtures.py` there (see its README).
dexdash must return the same actions: deterministic heads to 1e-6, seeded sampling to 1e-4.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dexdash.errors import CheckpointError
from dexdash.policy import load_agent, read_agent_info
from dexdash.policy.algos.bc.policy import BCPolicy
from dexdash.policy.algos.diffusion_policy.policy import DiffusionPolicy
from tests.helpers.robomimic import FIXTURES, dexdash_actions, load_fixture

CASES = sorted(p.parent.name for p in FIXTURES.glob("*/model.pth"))
# Deterministic heads to 1e-6; sampled actions (GMM, diffusion) to 1e-4 (robomimic's DDPM runs
# in diffusers 0.11.1, whose float32 operation order differs from this sampler's by ~1e-5).
TOLERANCE = {
    "bc_mlp": 1e-6,
    "bc_norm": 1e-6,
    "bc_gaussian": 1e-6,
    "bc_rnn": 1e-6,
    "v03_bc": 1e-6,
    "v03_bc_rnn": 1e-6,
    "v04_bc": 1e-6,
    "v04_bc_rnn": 1e-6,
    "bc_gmm": 1e-4,
    "bc_rnn_gmm": 1e-4,
    "dp_ddpm_ema": 1e-4,
    "dp_ddim": 1e-4,
}


def _fixture(case: str) -> tuple[dict, dict[str, np.ndarray], dict[str, np.ndarray]]:
    return load_fixture(FIXTURES / case)


def test_every_case_has_a_tolerance():
    assert CASES and set(CASES) == set(TOLERANCE)


@pytest.mark.parametrize("case", CASES)
def test_robomimic_checkpoints_act_as_in_robomimic(case):
    torch.set_num_threads(1)  # as the fixtures were made: float32 sums in the same order
    meta, obs, expected = _fixture(case)
    seeds = [ep["torch_seed"] for ep in meta["rollout"]["episodes"]]
    actions = dexdash_actions(FIXTURES / case / "model.pth", obs, seeds)
    assert actions.shape == expected["actions"].shape
    assert actions.dtype == np.float64
    diff = np.abs(actions - expected["actions"]).max()
    assert diff <= TOLERANCE[case], f"{case}: max |dexdash - robomimic| = {diff:.3g}"


@pytest.mark.parametrize("case", CASES)
def test_robomimic_checkpoints_are_read_as_robomimic_reads_them(case):
    meta, _, _ = _fixture(case)
    info = read_agent_info(str(FIXTURES / case / "model.pth"))  # torch-free, as a server reads
    assert info.algo_name == meta["policy"]["algo_name"]
    policy, _ = load_agent(FIXTURES / case / "model.pth", device="cpu")
    order = meta["policy"]["obs_keys_feature_order"]
    assert list(policy.spec.obs_keys) == order == sorted(order)
    assert order != meta["policy"]["obs_keys_config_order"]  # the config's order is not used
    if isinstance(policy, DiffusionPolicy):
        assert policy.num_inference_steps == len(meta["dp"]["timesteps"])
        assert policy.scheduler.timesteps.tolist() == meta["dp"]["timesteps"]
    else:
        assert isinstance(policy, BCPolicy)


def test_the_diffusion_policy_acts_on_the_ema_weights_only_when_ema_is_enabled():
    meta, obs, expected = _fixture("dp_ddpm_ema")
    torch.set_num_threads(1)
    seeds = [ep["torch_seed"] for ep in meta["rollout"]["episodes"]]
    raw = torch.load(FIXTURES / "dp_ddpm_ema" / "model.pth", weights_only=True)
    assert raw["model"]["ema"] is not None
    diff_live = meta["policy"]["max_abs_action_diff_with_live_nets_instead_of_ema"]
    assert diff_live > 1e-2  # the two sets of weights act measurably differently
    actions = dexdash_actions(FIXTURES / "dp_ddpm_ema" / "model.pth", obs, seeds)
    assert np.abs(actions - expected["actions"]).max() < diff_live / 100


def _edited(tmp_path, case: str, edit) -> str:
    """The fixture `case` with its config changed by `edit(config)` (and `edit` may change
    the checkpoint dict too), saved under tmp_path."""
    raw = torch.load(FIXTURES / case / "model.pth", weights_only=True)
    config = json.loads(raw["config"])
    edit(config, raw)
    raw["config"] = json.dumps(config)
    path = tmp_path / f"{case}_edited.pth"
    torch.save(raw, path)
    return str(path)


def _set(dotted: str, value):
    def edit(config, raw):
        *parents, leaf = dotted.split(".")
        node = config
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value

    return edit


@pytest.mark.parametrize(
    ("case", "edit", "message"),
    [
        ("bc_mlp", _set("algo.vae.enabled", True), "VAE policy is not supported"),
        ("bc_mlp", _set("algo.transformer.enabled", True), "TRANSFORMER policy is not"),
        ("bc_rnn", _set("algo.rnn.open_loop", True), "open_loop is true"),
        ("bc_gmm", _set("algo.gmm.low_noise_eval", False), "low_noise_eval is false"),
        ("bc_mlp", _set("train.frame_stack", 3), "frame_stack > 1 for a bc policy"),
        ("bc_gmm", _set("algo.gaussian.enabled", True), "both true; pick one"),
        ("bc_rnn", _set("algo.rnn.rnn_type", "RNN"), "supported: LSTM, GRU"),
        ("bc_norm", _set("train.action_config.actions.format", "rot_6d"), "rot_6d"),
        (
            "bc_mlp",
            _set("observation.modalities.obs.depth", ["agentview_depth"]),
            "reads depth observations",
        ),
        ("dp_ddpm_ema", lambda config, raw: raw["model"].pop("ema"), "untrained EMA copy"),
    ],
)
def test_what_dexdash_cannot_run_is_refused_by_name(tmp_path, case, edit, message):
    path = _edited(tmp_path, case, edit)
    with pytest.raises(CheckpointError, match=message):
        read_agent_info(path)  # torch-free, before any job is queued
    with pytest.raises(CheckpointError, match=message):
        load_agent(path, device="cpu")


def test_other_robomimic_algorithms_are_refused_by_name(tmp_path):
    def iql(config, raw):
        config["algo_name"] = raw["algo_name"] = "iql"

    with pytest.raises(CheckpointError, match="unsupported algo_name 'iql'; supported: bc"):
        read_agent_info(_edited(tmp_path, "bc_mlp", iql))
