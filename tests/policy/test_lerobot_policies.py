"""LeRobot pretrained policies in dexdash, held to the actions the real LeRobot 0.4.4 returned
(`tests/fixtures/lerobot/policies/<case>/actions.json`, made by
`tools/make_lerobot_policy_fixtures.py` on the export's frames; the image cases on the
source's camera images, upsampled); batching; refusals.

Diffusion's actions match too: a row seeded with `s` draws its noise from a generator seeded
with `s`, the stream LeRobot draws from after `torch.manual_seed(s)` (the fixtures' seed is
1000 + the episode)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import dexdash
from dexdash.cli import main
from dexdash.errors import CheckpointError, PolicyError
from dexdash.io.hdf5 import DatasetReader
from dexdash.policy.agents.loader import open_agent, read_agent_info
from dexdash.policy.checkpoint.obs_spec import env_kwargs_for_obs
from tests.helpers.fresh import printed_by_fresh_python
from tests.helpers.lerobot import FIXTURES, POLICIES, policy_dir, upsample

CASES = ("act", "act_ensemble", "diffusion", "diffusion_ddim", "act_image", "diffusion_image")
SEED = 1000


@pytest.fixture(scope="module")
def episodes():
    with DatasetReader(FIXTURES / "source.hdf5") as reader:
        return [reader.episode(d) for d in reader.demo_names]


def _steps(episode, *, images: bool = False):
    steps = [{k: v[t] for k, v in episode.obs.items()} for t in range(len(episode))]
    for obs in steps:
        image = obs.pop("agentview_image")
        if images:
            obs["agentview_image"] = upsample(image)
    return steps


@pytest.mark.parametrize("case", CASES)
def test_policies_act_as_lerobot_on_the_same_observations(case, episodes, tmp_path):
    recorded = json.loads((POLICIES / case / "actions.json").read_text())
    assert recorded["lerobot"] == "0.4.4"
    policy, info = dexdash.policy_from_checkpoint(policy_dir(case, tmp_path), device="cpu")
    assert info.algo_name == f"lerobot_{recorded['case']['type']}"
    images = case.endswith("_image")
    for e, (episode, expected) in enumerate(zip(episodes, recorded["episodes"], strict=True)):
        policy.start_episode(1, seeds=[SEED + e])
        actions = np.stack([policy(obs) for obs in _steps(episode, images=images)])
        np.testing.assert_allclose(actions, expected, rtol=0, atol=1e-5)


@pytest.mark.parametrize("case", ["act_image", "diffusion_image"])
def test_image_policies_read_the_camera(case, episodes, tmp_path):
    info = read_agent_info(str(POLICIES / case))
    assert info.obs_keys[-1] == "agentview_image"
    assert env_kwargs_for_obs(info.config, info.shape_metadata) == {
        "camera_names": ["agentview"], "pointcloud": False,
        "camera_height": 64, "camera_width": 64,
    }  # fmt: skip
    policy = open_agent(str(policy_dir(case, tmp_path))).policy(device="cpu")
    obs = _steps(episodes[0], images=True)[0]
    policy.start_episode(1, seeds=[SEED])
    seen = policy(obs)
    policy.start_episode(1, seeds=[SEED])
    dark = policy({**obs, "agentview_image": obs["agentview_image"] // 4})
    assert np.abs(seen - dark).max() > 1e-4  # the image moves the action
    policy.start_episode(1)
    with pytest.raises(PolicyError, match=r"observation.images.agentview is \(3, 64, 64\)"):
        policy({**obs, "agentview_image": obs["agentview_image"][:32]})


def test_queue_and_ensemble_semantics(episodes):
    chunked = open_agent(str(POLICIES / "act")).policy(device="cpu")
    chunked.start_episode(1)
    for _ in _steps(episodes[0]):  # n_action_steps 3 of chunks of 5: a forward every 3rd step
        chunked(_steps(episodes[0])[0])
    assert chunked.inference_count == 4
    ensembled = open_agent(str(POLICIES / "act_ensemble")).policy(device="cpu")
    ensembled.start_episode(1)
    for obs in _steps(episodes[0]):
        ensembled(obs)
        assert ensembled.queued_actions(0) == 0
    assert ensembled.inference_count == len(episodes[0])
    diffusion = open_agent(str(POLICIES / "diffusion")).policy(device="cpu")
    diffusion.start_episode(1)  # unseeded: torch's global generator, as LeRobot
    diffusion(_steps(episodes[0])[0])
    assert diffusion.queued_actions(0) == 3  # n_action_steps 4 from the current step


@pytest.mark.parametrize("case", ["act_ensemble", "diffusion", "act_image", "diffusion_image"])
def test_rows_in_a_batch_act_as_alone(case, episodes, tmp_path):
    recorded = json.loads((POLICIES / case / "actions.json").read_text())["episodes"]
    policy = open_agent(str(policy_dir(case, tmp_path))).policy(device="cpu")
    policy.start_episode(2, seeds=[SEED, SEED + 1])
    steps = [_steps(e, images=case.endswith("_image")) for e in episodes]
    batched = np.stack([policy.act_batch([steps[0][t], steps[1][t]]) for t in range(len(steps[0]))])
    for row in range(2):
        np.testing.assert_allclose(batched[:, row], recorded[row], rtol=0, atol=1e-5)
    policy.restart_row(0, index=2, seed=SEED)
    np.testing.assert_allclose(
        policy.act_batch([steps[0][0], steps[1][0]])[0], recorded[0][0], atol=1e-5
    )


def _copy(tmp_path: Path, case: str = "act") -> Path:
    folder = tmp_path / case
    shutil.copytree(POLICIES / case, folder)
    return folder


def _edit(path: Path, change) -> None:
    value = json.loads(path.read_text())
    change(value)
    path.write_text(json.dumps(value))


def _add_camera(config, shape, backbone):
    config["input_features"]["observation.images.top"] = {"type": "VISUAL", "shape": shape}
    config["vision_backbone"] = backbone


def test_unsupported_policies_are_refused_by_name(tmp_path):
    info = read_agent_info(str(POLICIES / "act"))
    assert info.obs_keys[:3] == ("robot0_eef_pos", "robot0_eef_quat", "robot0_eef_hand")
    folder = _copy(tmp_path)
    cases = [
        ("config.json", lambda c: c.update(type="pi0"), "is a LeRobot 'pi0' policy; dexdash runs"),
        ("config.json", lambda c: c["input_features"].update(
            {"observation.images.sky": {"type": "VISUAL", "shape": [3, 8, 8]}}),
            "reads observation.images.sky; the env's cameras give observation.images.agentview"),
        ("config.json", lambda c: _add_camera(c, [3, 8, 8], "resnet34"),
            "has the vision backbone 'resnet34'; dexdash builds"),
        ("config.json", lambda c: _add_camera(c, [1, 8, 8], "resnet18"),
            r"dexdash renders one \(3, H, W\) size"),
        ("config.json", lambda c: c["output_features"]["action"].update(shape=[14]), "outputs"),
        ("policy_preprocessor.json", lambda c: c["steps"][0]["config"].update(
            rename_map={"a": "b"}), "renames observations"),
        ("policy_preprocessor.json", lambda c: c["steps"].append(
            {"registry_name": "tokenizer_processor", "config": {}}), "'tokenizer_processor'"),
        ("policy_postprocessor.json", lambda c: c["steps"][0]["config"].update(
            norm_map={"ACTION": "LOG"}), "normalisation mode LOG is not supported"),
    ]  # fmt: skip
    for name, change, reason in cases:
        shutil.rmtree(folder)
        folder = _copy(tmp_path)
        _edit(folder / name, change)
        with pytest.raises(CheckpointError, match=reason):
            read_agent_info(str(folder))
    (folder / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match=r"has no model\.safetensors"):
        read_agent_info(str(folder))
    with pytest.raises(CheckpointError, match="dp_eval_steps only applies"):
        read_agent_info(str(POLICIES / "act"), dp_eval_steps=5)


@pytest.mark.parametrize("case", ["act", "act_image"])
def test_dexdash_eval_runs_a_lerobot_policy_folder(case, tmp_path):
    """The image policy's camera is rendered at its size (64x64 agentview)."""
    argv = ["eval", "--agent", str(policy_dir(case, tmp_path)), "--env", "lift_box", "--n_rollouts",
            "2", "--horizon", "6", "--batch_size", "2", "--no_progress",
            "--json_path", str(tmp_path / "stats.json")]  # fmt: skip
    assert main(argv) == 0
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["Num_Episode"] == 2 and stats["Exception_Rate"] == 0.0


def test_serve_policy_serves_a_lerobot_policy_folder():
    from dexdash.serving.policy_server import load_served_agent

    policy, info = load_served_agent(str(POLICIES / "diffusion"), device="cpu")
    assert info.algo_name == "lerobot_diffusion"
    policy.start_episode(2, seeds=[SEED, SEED + 1])
    assert policy.act_rows([1], [_steps_of_source()[0]]).shape == (1, 46)


def _steps_of_source():
    with DatasetReader(FIXTURES / "source.hdf5") as reader:
        return _steps(reader.episode(0))


def test_diffusion_with_an_encoder_per_camera_reads_its_weights(episodes, tmp_path):
    """`use_separate_rgb_encoder_per_camera`: the weights under `rgb_encoder.0.`; with one
    camera the policy is the shared encoder's, action for action."""
    from safetensors.numpy import load_file, save_file

    shared = policy_dir("diffusion_image", tmp_path / "shared")
    separate = tmp_path / "separate"
    shutil.copytree(shared, separate)
    _edit(separate / "config.json", lambda c: c.update(use_separate_rgb_encoder_per_camera=True))
    prefix = "diffusion.rgb_encoder."
    weights = load_file(str(separate / "model.safetensors"))
    renamed = {k.replace(prefix, prefix + "0.", 1): v for k, v in weights.items()}
    save_file(renamed, str(separate / "model.safetensors"))
    steps = _steps(episodes[0], images=True)[:4]
    actions = []
    for folder in (shared, separate):
        policy = open_agent(str(folder)).policy(device="cpu")
        policy.start_episode(1, seeds=[SEED])
        actions.append(np.stack([policy(obs) for obs in steps]))
    np.testing.assert_array_equal(actions[0], actions[1])


@pytest.mark.parametrize("case", ["diffusion", "diffusion_ddim"])
def test_the_diffusion_samplers_step_as_the_diffusers_schedulers_lerobot_builds(case):
    """LeRobot's DDPM and DDIM are today's diffusers schedulers, built from the config's
    fields: dexdash's samplers take the same steps bit for bit, from the config alone."""
    from diffusers import DDIMScheduler, DDPMScheduler

    from dexdash.policy.lerobot.diffusion import _scheduler

    cfg = json.loads((POLICIES / case / "config.json").read_text())
    fields = ("num_train_timesteps", "beta_start", "beta_end", "beta_schedule",
              "clip_sample", "clip_sample_range", "prediction_type")  # fmt: skip
    kind = {"DDPM": DDPMScheduler, "DDIM": DDIMScheduler}[cfg["noise_scheduler_type"]]
    theirs = kind(**{k: cfg[k] for k in fields})
    theirs.set_timesteps(cfg["num_inference_steps"] or cfg["num_train_timesteps"])
    ours = _scheduler(cfg)
    assert torch.equal(ours.timesteps, theirs.timesteps)
    g = torch.Generator().manual_seed(0)
    a = b = torch.randn((3, 16, 46), generator=g)
    for t in ours.timesteps:
        output = torch.randn((3, 16, 46), generator=g)
        seeds = [int(t) * 10 + k for k in range(3)]
        a = ours.step(output, t, a, generator=[torch.Generator().manual_seed(s) for s in seeds])
        b = theirs.step(
            output, t, b, generator=[torch.Generator().manual_seed(s) for s in seeds]
        ).prev_sample
        assert torch.equal(a, b), f"step t={int(t)} differs"


def test_a_lerobot_diffusion_policy_loads_without_diffusers(tmp_path):
    folder = policy_dir("diffusion", tmp_path)
    code = (
        "import sys; import dexdash; "
        f"policy, info = dexdash.policy_from_checkpoint({str(folder)!r}, device='cpu'); "
        "print(info.algo_name, 'diffusers' in sys.modules)"
    )
    assert printed_by_fresh_python(code) == ["lerobot_diffusion", "False"]


def test_an_unknown_noise_scheduler_is_refused_with_the_known_ones(tmp_path):
    folder = _copy(tmp_path, "diffusion")
    _edit(folder / "config.json", lambda c: c.update(noise_scheduler_type="DPMSolver"))
    with pytest.raises(
        CheckpointError, match="noise_scheduler_type 'DPMSolver' is not one of DDPM, DDIM"
    ):
        dexdash.policy_from_checkpoint(folder, device="cpu")
