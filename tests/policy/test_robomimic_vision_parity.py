"""robomimic's image policies act in dexdash as in robomimic.

Each folder under tests/fixtures/robomimic_vision holds a checkpoint written by robomimic's
`train.py` on images (its ResNet-18 trunks stripped and rebuilt from a formula by
`refill.py` there, checked against the sha256 of what robomimic ran), the observations and
the actions robomimic's `RolloutPolicy` returned, made by `make_vision_fixtures.py` (see
the README there).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from dexdash.policy import load_agent
from dexdash.policy.algos.diffusion_policy.policy import DiffusionPolicy
from dexdash.policy.algos.step_inputs import batch_inputs, stack_inputs, step_inputs
from tests.helpers.robomimic import dexdash_actions, load_fixture

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "robomimic_vision"
CASES = sorted(p.parent.name for p in FIXTURES.glob("*/model.pth"))
TOLERANCE = 1e-5  # the bar; float32 convolutions summed in another order


def _refill():
    spec = importlib.util.spec_from_file_location("refill", FIXTURES / "refill.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def full_models(tmp_path_factory):
    """The full checkpoints, rebuilt once (sha256-checked against what robomimic ran)."""
    refill = _refill()
    out = tmp_path_factory.mktemp("robomimic_vision")
    return {case: refill.write_full(FIXTURES / case, out / f"{case}.pth") for case in CASES}


def test_there_are_image_cases():
    assert {"bc_rgb", "dp_rgb"} <= set(CASES)


@pytest.mark.parametrize("case", CASES)
def test_robomimic_image_checkpoints_act_as_in_robomimic(case, full_models):
    torch.set_num_threads(1)
    meta, obs, expected = load_fixture(FIXTURES / case)
    seeds = [ep["torch_seed"] for ep in meta["rollout"]["episodes"]]
    actions = dexdash_actions(full_models[case], obs, seeds)
    assert actions.shape == expected["actions"].shape
    np.testing.assert_allclose(actions, expected["actions"], rtol=0, atol=TOLERANCE)


@pytest.mark.parametrize("case", CASES)
def test_the_encoder_features_are_robomimics(case, full_models):
    """What robomimic's hooks recorded of its encoder: every step's features (bc), every
    inference's conditioning of the To stacked frames (diffusion policy)."""
    torch.set_num_threads(1)
    _, obs, expected = load_fixture(FIXTURES / case)
    policy, _ = load_agent(full_models[case], device="cpu")
    spec = policy.spec
    episodes, steps = obs["robot0_eef_pos"].shape[:2]

    def inputs(e: int, frames: list[int]):
        return [step_inputs(spec, {k: obs[k][e, f] for k in spec.order}) for f in frames]

    for e in range(episodes):
        if isinstance(policy, DiffusionPolicy):
            to = policy.settings.observation_horizon
            encoder = policy.nets["policy"]["obs_encoder"]
            for i, step in enumerate(expected["dp/inference_steps"][e]):
                frames = [max(0, int(step) - to + 1 + j) for j in range(to)]
                stacked = stack_inputs([inputs(e, frames)])
                with torch.no_grad():
                    cond = encoder(*stacked.tensors("cpu")).flatten(start_dim=1)[0].numpy()
                np.testing.assert_allclose(cond, expected["dp/global_cond"][e, i], atol=TOLERANCE)
        else:
            batch = batch_inputs(inputs(e, list(range(steps))))
            with torch.no_grad():
                features = policy.actor.nets["encoder"](*batch.tensors("cpu")).numpy()
            np.testing.assert_allclose(
                features, expected["encoder/features"][e, :, 0], rtol=0, atol=TOLERANCE
            )
