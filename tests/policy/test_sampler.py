"""The inference samplers against diffusers' schedulers: the same steps, bit for bit, and
no diffusers import when a diffusion policy is loaded for inference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler

from dexdash.policy.algos.diffusion_policy.sampler import (
    BETA_SCHEDULES,
    DDIMSampler,
    DDPMSampler,
    betas,
)
from tests.helpers.fresh import printed_by_fresh_python

SHAPE = (3, 8, 5)  # batch, prediction horizon, action dims


def _inputs(seed: int) -> tuple[torch.Tensor, list[torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    sample = torch.randn(SHAPE, generator=g)
    outputs = [torch.randn(SHAPE, generator=g) * 1.5 for _ in range(12)]
    return sample, outputs


@pytest.mark.parametrize("schedule", BETA_SCHEDULES)
def test_the_betas_are_diffusers_betas(schedule):
    torch.testing.assert_close(
        betas(schedule, 100), DDPMScheduler(100, beta_schedule=schedule).betas, rtol=0, atol=0
    )


@pytest.mark.parametrize("schedule", ["linear", "scaled_linear"])
def test_the_linear_betas_take_their_bounds_as_diffusers_does(schedule):
    bounds = {"beta_start": 0.0003, "beta_end": 0.05}
    theirs = DDPMScheduler(50, beta_schedule=schedule, **bounds).betas
    torch.testing.assert_close(betas(schedule, 50, **bounds), theirs, rtol=0, atol=0)


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
@pytest.mark.parametrize("schedule", ["squaredcos_cap_v2", "linear"])
@pytest.mark.parametrize("clip_sample", [True, False])
@pytest.mark.parametrize("generators", ["one", "per_row", "none"])
def test_ddpm_diffusers_rule_steps_equal_diffusers(
    prediction_type, schedule, clip_sample, generators
):
    kwargs = {
        "num_train_timesteps": 100,
        "beta_schedule": schedule,
        "clip_sample": clip_sample,
        "prediction_type": prediction_type,
    }
    ours, theirs = DDPMSampler(rule="diffusers", **kwargs), DDPMScheduler(**kwargs)
    ours.set_timesteps(10)
    theirs.set_timesteps(10)
    assert torch.equal(ours.timesteps, theirs.timesteps)

    def make_generators(seed):
        if generators == "one":
            return torch.Generator().manual_seed(seed)
        if generators == "per_row":
            return [torch.Generator().manual_seed(seed + k) for k in range(SHAPE[0])]
        torch.manual_seed(seed)  # the global generator, reset the same for both runs
        return None

    sample, outputs = _inputs(1)
    a = b = sample
    for t, output in zip(ours.timesteps, outputs, strict=False):
        g = make_generators(int(t))
        a = ours.step(output, t, a, generator=g)
        g = make_generators(int(t))
        b = theirs.step(model_output=output, timestep=t, sample=b, generator=g).prev_sample
        assert torch.equal(a, b), f"step t={int(t)} differs"


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
@pytest.mark.parametrize(("set_alpha_to_one", "steps_offset"), [(True, 0), (False, 1)])
def test_ddim_steps_equal_diffusers(prediction_type, set_alpha_to_one, steps_offset):
    kwargs = {
        "num_train_timesteps": 100,
        "beta_schedule": "squaredcos_cap_v2",
        "clip_sample": True,
        "prediction_type": prediction_type,
        "set_alpha_to_one": set_alpha_to_one,
        "steps_offset": steps_offset,
    }
    ours, theirs = DDIMSampler(**kwargs), DDIMScheduler(**kwargs)
    ours.set_timesteps(10)
    theirs.set_timesteps(10)
    assert torch.equal(ours.timesteps, theirs.timesteps)
    sample, outputs = _inputs(2)
    a = b = sample
    for t, output in zip(ours.timesteps, outputs, strict=False):
        a = ours.step(output, t, a)
        b = theirs.step(model_output=output, timestep=t, sample=b).prev_sample
        assert torch.equal(a, b), f"step t={int(t)} differs"


def test_bad_settings_are_refused_with_what_is_allowed():
    with pytest.raises(ValueError, match="squaredcos_cap_v2"):
        DDPMSampler(
            num_train_timesteps=10, beta_schedule="cosine", clip_sample=True,
            prediction_type="epsilon",
        )  # fmt: skip
    with pytest.raises(ValueError, match="epsilon, sample"):
        DDIMSampler(
            num_train_timesteps=10, beta_schedule="linear", clip_sample=True,
            prediction_type="v_prediction",
        )  # fmt: skip
    sampler = DDPMSampler(
        num_train_timesteps=10, beta_schedule="linear", clip_sample=True, prediction_type="sample"
    )
    with pytest.raises(ValueError, match=r"1\.\.10"):
        sampler.set_timesteps(11)


def test_loading_the_demo_policy_does_not_import_diffusers():
    code = (
        "import sys; from dexdash.policy.agents.loader import load_agent; "
        "policy, info = load_agent('demo'); "
        "print(info.algo_name, 'diffusers' in sys.modules)"
    )
    assert printed_by_fresh_python(code) == ["diffusion_policy", "False"]


STEPS_0_11_1 = Path(__file__).parents[1] / "fixtures" / "robomimic" / "diffusers_0_11_1_steps.npz"


@pytest.mark.parametrize("case", ["ddpm_100_100", "ddpm_100_10", "ddpm_100_7", "ddim_100_10"])
def test_the_robomimic_rule_steps_as_diffusers_0_11_1(case):
    """robomimic's diffusion policy runs diffusers 0.11.1 (its pin); the steps that version
    took on fixed inputs are recorded (make_robomimic_fixtures.py scheduler-steps)."""
    with np.load(STEPS_0_11_1) as data:
        assert str(data["diffusers_version"]) == "0.11.1"
        timesteps, outputs, samples = (
            data[f"{case}/{k}"] for k in ("timesteps", "model_outputs", "samples")
        )
    kind, train_steps, steps = case.split("_")
    kwargs = {
        "num_train_timesteps": int(train_steps),
        "beta_schedule": "squaredcos_cap_v2",
        "clip_sample": True,
        "prediction_type": "epsilon",
    }
    sampler = DDPMSampler(**kwargs) if kind == "ddpm" else DDIMSampler(**kwargs)
    sampler.set_timesteps(int(steps))
    np.testing.assert_array_equal(sampler.timesteps.numpy(), timesteps)
    noise = torch.Generator().manual_seed(0)
    sample = torch.from_numpy(samples[0])
    for i, t in enumerate(sampler.timesteps):
        sample = sampler.step(torch.from_numpy(outputs[i]), t, sample, generator=noise)
        # Equal here; the margin is for another CPU's vector code (today's rule is 2e-5 off at
        # 100/100 steps and 2.1 off at 100/10).
        np.testing.assert_allclose(sample.numpy(), samples[i + 1], rtol=0, atol=1e-6)
