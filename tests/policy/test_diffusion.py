"""The diffusion policy at rollout time: schedulers, steps, action queue, batching, EMA."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dexdash.errors import CheckpointError
from dexdash.policy import load_agent, policy_from_checkpoint
from dexdash.policy.algos.diffusion_policy.config import config_unet_sizes
from dexdash.policy.algos.diffusion_policy.policy import (
    DiffusionPolicy,
    build_nets,
    diffusion_settings,
)
from dexdash.policy.algos.step_inputs import seeded_generators
from dexdash.policy.base import Policy
from dexdash.policy.checkpoint.file import load_checkpoint
from dexdash.policy.nn.unet import ConditionalUnet1D
from tests.helpers.policies import OBS_DIM, dp_checkpoint_dict, make_obs, write_dp_checkpoint

TO, TA, TP = 2, 4, 8


def count_forward_calls(policy: DiffusionPolicy) -> list[int]:
    calls = [0]

    def hook(module, args, output):
        calls[0] += 1

    policy.noise_pred_net.register_forward_hook(hook)
    return calls


@pytest.mark.parametrize("scheduler", ["ddpm", "ddim"])
def test_schedulers_give_finite_actions(tmp_path, scheduler):
    path = write_dp_checkpoint(tmp_path / f"{scheduler}.pth", scheduler)
    policy, info = load_agent(path, device="cpu")
    assert isinstance(policy, DiffusionPolicy) and isinstance(policy, Policy)
    assert info.algo_name == "diffusion_policy"
    assert policy.settings.scheduler == scheduler
    assert type(policy.scheduler).__name__ == f"{scheduler.upper()}Sampler"
    policy.start_episode()
    action = policy(make_obs())
    assert action.shape == (46,) and np.all(np.isfinite(action))


# (dp_eval_steps, UNet calls per inference): DDIM runs n steps; robomimic's DDPM (diffusers
# 0.11.1) runs the timesteps arange(0, T, T // n), more than n when n does not divide T = 20.
DENOISING_STEPS = {
    "ddpm": ((None, 7), (6, 7), (5, 5), (4, 4), (1, 1)),
    "ddim": ((None, 4), (3, 3), (1, 1)),
}


@pytest.mark.parametrize("scheduler", ["ddpm", "ddim"])
def test_dp_eval_steps_sets_the_denoising_steps_run(tmp_path, scheduler):
    path = write_dp_checkpoint(tmp_path / "dp.pth", scheduler)
    for steps, expected in DENOISING_STEPS[scheduler]:
        policy, _ = load_agent(path, device="cpu", dp_eval_steps=steps)
        calls = count_forward_calls(policy)
        policy.start_episode()
        policy(make_obs())
        assert calls[0] == expected
        assert policy.num_inference_steps == expected


def test_dp_eval_steps_out_of_range_is_a_checkpoint_error(dp_path):
    with pytest.raises(CheckpointError, match="exceed the 20 training timesteps"):
        load_agent(dp_path, dp_eval_steps=21)
    with pytest.raises(CheckpointError, match="dp_eval_steps must be an int >= 1"):
        load_agent(dp_path, dp_eval_steps=0)


def test_action_queue_executes_exactly_ta_actions_per_inference(dp_path):
    policy, _ = policy_from_checkpoint(dp_path, device="cpu")
    calls = count_forward_calls(policy)
    policy.start_episode()
    steps = 3 * TA + 1
    for t in range(steps):
        policy(make_obs(t))
    assert policy.inference_count == 4  # at steps 0, TA, 2 TA, 3 TA
    assert calls[0] == 4 * policy.num_inference_steps
    policy.start_episode()
    policy(make_obs())
    assert policy.inference_count == 5  # a new episode infers at once


def test_executed_actions_are_the_chunk_slice_after_padded_history(dp_path):
    policy, _ = policy_from_checkpoint(dp_path, device="cpu")
    policy.start_episode(seeds=[7])
    observations = [make_obs(t) for t in range(2 * TA)]
    actions = np.stack([policy(obs) for obs in observations])

    reference, _ = policy_from_checkpoint(dp_path, device="cpu")
    generator = torch.Generator().manual_seed(7)
    features = [reference.spec.features(obs) for obs in observations]
    first = reference.sample_chunk(np.stack([features[0]] * TO)[None], generators=[generator])
    second = reference.sample_chunk(
        np.stack(features[TA - 1 : TA + 1])[None], generators=[generator]
    )
    expected = [
        reference.spec.action_normalizer.unnormalize(chunk[0, TO - 1 : TO - 1 + TA])
        for chunk in (first, second)
    ]
    np.testing.assert_allclose(actions, np.concatenate(expected), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("scheduler", ["ddpm", "ddim"])
def test_batched_rows_equal_single_runs_with_the_same_seeds(tmp_path, scheduler):
    path = write_dp_checkpoint(tmp_path / "dp.pth", scheduler)
    seeds = [3, 4, 5]
    steps = TA + 2
    streams = [[make_obs(10 * row + t) for t in range(steps)] for row in range(len(seeds))]

    batched, _ = policy_from_checkpoint(path, device="cpu")
    batched.start_episode(len(seeds), seeds=seeds)
    got = np.stack([batched.act_batch([s[t] for s in streams]) for t in range(steps)], axis=1)
    assert got.shape == (len(seeds), steps, 46)
    assert batched.inference_count == 2

    single, _ = policy_from_checkpoint(path, device="cpu")
    for row, seed in enumerate(seeds):
        single.start_episode(seeds=[seed])
        expected = np.stack([single(obs) for obs in streams[row]])
        np.testing.assert_allclose(got[row], expected, rtol=1e-4, atol=1e-5)
    assert not np.allclose(got[0], got[1])


def test_global_seed_makes_unseeded_runs_repeatable(dp_path):
    policy, _ = policy_from_checkpoint(dp_path, device="cpu")
    runs = []
    for _ in range(2):
        torch.manual_seed(11)
        policy.start_episode()
        runs.append(policy(make_obs()))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_batch_size_must_match_start_episode(dp_path):
    policy, _ = policy_from_checkpoint(dp_path, device="cpu")
    policy.start_episode(2)
    with pytest.raises(ValueError, match="got 1 observations; start_episode\\(n=2\\)"):
        policy.act_batch([make_obs()])
    with pytest.raises(ValueError, match="give one per episode"):
        policy.start_episode(2, seeds=[1])
    with pytest.raises(ValueError, match="n must be an int >= 1"):
        policy.start_episode(0)


def test_missing_observation_key_is_named(dp_path):
    policy, _ = policy_from_checkpoint(dp_path, device="cpu")
    obs = make_obs()
    del obs["object_pos"]
    with pytest.raises(ValueError, match="lacks key\\(s\\) object_pos"):
        policy(obs)


def test_ema_weights_are_used_when_present(tmp_path):
    for ema in (True, False):
        data = dp_checkpoint_dict(ema=ema)
        path = write_dp_checkpoint(tmp_path / f"ema_{ema}.pth", ema=ema)
        policy, _ = policy_from_checkpoint(path, device="cpu")
        expected = data["model"]["ema"] if ema else data["model"]["nets"]
        for key, value in policy.nets.state_dict().items():
            torch.testing.assert_close(value, expected[key])


def test_state_dict_uses_robomimic_names(dp_path):
    keys = set(load_checkpoint(dp_path).model["nets"])
    assert all(k.startswith("policy.noise_pred_net.") for k in keys)
    for name in (
        "policy.noise_pred_net.diffusion_step_encoder.1.weight",
        "policy.noise_pred_net.down_modules.0.0.blocks.0.block.0.weight",
        "policy.noise_pred_net.down_modules.0.0.cond_encoder.1.weight",
        "policy.noise_pred_net.down_modules.0.0.residual_conv.weight",
        "policy.noise_pred_net.down_modules.0.2.conv.weight",
        "policy.noise_pred_net.mid_modules.1.blocks.1.block.1.weight",
        "policy.noise_pred_net.up_modules.0.2.conv.weight",
        "policy.noise_pred_net.final_conv.1.weight",
    ):
        assert name in keys


def test_unet_default_sizes_and_shapes():
    settings = diffusion_settings({})
    assert settings.down_dims == (256, 512, 1024)
    assert (settings.kernel_size, settings.n_groups) == (5, 8)
    assert (
        settings.observation_horizon,
        settings.action_horizon,
        settings.prediction_horizon,
    ) == (2, 8, 16)
    assert settings.scheduler == "ddpm" and settings.num_inference_timesteps == 100
    net = ConditionalUnet1D(46, 2 * OBS_DIM, diffusion_step_embed_dim=16, down_dims=(16, 32, 64))
    out = net(torch.zeros(3, 16, 46), torch.tensor(5), global_cond=torch.zeros(3, 2 * OBS_DIM))
    assert out.shape == (3, 16, 46)


def test_config_errors_name_the_setting():
    settings = diffusion_settings({"algo": {"horizon": {"prediction_horizon": 10}}})
    with pytest.raises(ValueError, match="not divisible by 4"):
        config_unet_sizes(settings, obs_dim=OBS_DIM, action_dim=46)
    with pytest.raises(ValueError, match="exceeds prediction_horizon"):
        diffusion_settings({"algo": {"horizon": {"observation_horizon": 10}}})
    with pytest.raises(ValueError, match="enable one"):
        diffusion_settings({"algo": {"ddpm": {"enabled": False}, "ddim": {"enabled": False}}})
    ddim = diffusion_settings({"algo": {"ddim": {"enabled": True}}})
    assert ddim.scheduler == "ddim" and ddim.num_inference_timesteps == 10


def test_build_nets_has_no_obs_encoder_parameters():
    settings = diffusion_settings({"algo": {"unet": {"down_dims": [8, 16]}}})
    nets = build_nets(config_unet_sizes(settings, obs_dim=OBS_DIM, action_dim=46), obs_dim=OBS_DIM)
    assert not list(nets["policy"]["obs_encoder"].parameters())


def test_zero_std_is_guarded_and_stats_are_applied(dp_path):
    policy, _ = policy_from_checkpoint(dp_path, device="cpu")
    ckpt = load_checkpoint(dp_path)
    norm = policy.spec.obs_normalizer
    quat_start = OBS_DIM - 4  # object_quat is last; its first std is 0 in the fixture
    assert norm.scale[quat_start] == 1.0
    mean = ckpt.obs_normalization_stats["robot0_eef_pos"]["mean"][0]
    std = ckpt.obs_normalization_stats["robot0_eef_pos"]["std"][0]
    obs = make_obs()
    np.testing.assert_allclose(
        policy.spec.features(obs)[:6], (obs["robot0_eef_pos"] - mean) / std, rtol=1e-5
    )


def test_two_threads_that_reach_the_trace_at_once_share_one(dp_path):
    """Two lanes may ask for their first traced chunk together: one trace is made (its
    parameters' requires_grad is off only meanwhile), and both get the module's chunks."""
    from concurrent.futures import ThreadPoolExecutor

    traced, _ = load_agent(dp_path, device="cpu")
    traced.trace_after_chunks = 0
    eager, _ = load_agent(dp_path, device="cpu")
    eager.trace_unet = False
    rng = np.random.default_rng(1)
    hists = [rng.standard_normal((2, TO, OBS_DIM)).astype(np.float32) for _ in range(2)]
    seeds = [[0, 1], [2, 3]]

    def chunk(k: int) -> np.ndarray:
        return traced.sample_chunk(hists[k], generators=seeded_generators(seeds[k]))

    for _ in range(3):
        traced._traced = None
        with ThreadPoolExecutor(2) as pool:
            chunks = list(pool.map(chunk, range(2)))
        for k in range(2):
            expected = eager.sample_chunk(hists[k], generators=seeded_generators(seeds[k]))
            assert np.array_equal(chunks[k], expected)
        assert traced._traced is not None
        assert all(p.requires_grad for p in traced.noise_pred_net.parameters())


def test_the_traced_unet_samples_the_same_chunks_bit_for_bit(dp_path):
    """`sample_chunk` on the CPU runs the UNet's TorchScript trace: the same chunks as the
    module itself, bit for bit, at every batch size and past the executor's first runs."""
    traced, _ = load_agent(dp_path, device="cpu")
    traced.trace_after_chunks = 2  # the first chunks run the module, the others its trace
    eager, _ = load_agent(dp_path, device="cpu")
    eager.trace_unet = False
    rng = np.random.default_rng(0)
    for k in range(4):
        for batch in (3, 1, 16):
            hist = rng.standard_normal((batch, TO, OBS_DIM)).astype(np.float32)
            seeds = list(range(k, k + batch))
            chunks = [
                p.sample_chunk(hist, generators=seeded_generators(seeds)) for p in (traced, eager)
            ]
            assert np.array_equal(chunks[0], chunks[1]), (k, batch)
    assert traced._traced is not None and eager._traced is None
    calls = count_forward_calls(traced)  # a hooked module runs as itself
    traced.sample_chunk(hist, generators=seeded_generators(seeds))
    assert calls[0] == traced.num_inference_steps
