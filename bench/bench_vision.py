"""Benchmark of vision observations: env step rate with cameras and a point cloud, and the
latency of an image diffusion policy.

Run from the repository root: `MUJOCO_GL=egl python bench/bench_vision.py [--steps N]
[--repeats R] [--device D] [--threads T]`.

Part 1, env step rate: `BimanualEnv("lift_box")` stepped `--steps` times (default 100) with
a held action (the arms' start pose), for low-dim observations only, one and two cameras
(agentview, top) at 84x84 and 128x128, and a 1000-point colored cloud (from a 128x128 depth
and color render of agentview). Each round runs every configuration once in turn, so all
of them see the same machine load; the figure is the median (min-max) of `--repeats`
rounds (default 5) in steps per second, and the ratio to low-dim. The renderer is the
env's own (EGL: Mesa's llvmpipe on a CPU machine, the GPU's driver on a GPU machine).

Part 2, policy latency: a randomly initialised image diffusion policy of robomimic's image
template (VisualCore: ResNet18Conv with GroupNorm, SpatialSoftmax 32, 64 features; one
84x84 camera cropped to 76x76, plus the 46 low-dim values), robomimic's default UNet
(down_dims 256/512/1024), To 2, DDIM 10 steps, on `--device`. The figure is one inference
(encode the To frames, 10 denoising steps) at batch 1 and 16: median (min-max) of
`--repeats` timed calls after two warm-up calls, and per row.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
import torch
from bench_policy import command_line, machine_lines

from dexdash.contract import ACTION_DIM, LOW_DIM_OBS_KEYS
from dexdash.policy.algos import DIFFUSION_POLICY, default_config
from dexdash.policy.algos.diffusion_policy.config import config_unet_sizes
from dexdash.policy.algos.diffusion_policy.policy import (
    DiffusionPolicy,
    build_nets,
    diffusion_settings,
)
from dexdash.policy.algos.step_inputs import StepInputs
from dexdash.policy.checkpoint.file import Checkpoint
from dexdash.policy.checkpoint.obs_spec import obs_spec
from dexdash.policy.checkpoint.robomimic_form import shape_metadata
from dexdash.policy.nn.obs_encoder import ObservationGroupEncoder
from dexdash.policy.train.observations import rgb_encoder
from dexdash.sim import BimanualEnv

ENV_CASES = {
    "low-dim": {},
    "1 cam 84x84": {"camera_names": ["agentview"], "camera_height": 84, "camera_width": 84},
    "2 cams 84x84": {"camera_names": ["agentview", "top"], "camera_height": 84, "camera_width": 84},
    "1 cam 128x128": {"camera_names": ["agentview"], "camera_height": 128, "camera_width": 128},
    "2 cams 128x128": {
        "camera_names": ["agentview", "top"],
        "camera_height": 128,
        "camera_width": 128,
    },
    "cloud 1000 pts": {
        "pointcloud": True,
        "pointcloud_points": 1000,
        "camera_height": 128,
        "camera_width": 128,
    },
}


def _rate(env: BimanualEnv, steps: int) -> float:
    obs = env.reset()
    hold = np.concatenate(
        [obs["robot0_eef_pos"][:3], obs["robot0_eef_pos"][3:], obs["robot0_eef_quat"], np.zeros(32)]
    )
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(hold)
    return steps / (time.perf_counter() - t0)


def env_rates(steps: int, repeats: int) -> None:
    envs = {name: BimanualEnv("lift_box", seed=0, **kw) for name, kw in ENV_CASES.items()}
    rates: dict[str, list[float]] = {name: [] for name in envs}
    for env in envs.values():
        _rate(env, 5)  # warm-up: renderer contexts, first frames
    for _ in range(repeats):
        for name, env in envs.items():
            rates[name].append(_rate(env, steps))
    base = statistics.median(rates["low-dim"])
    print(f"\nenv step rate, lift_box, {steps} steps a round, {repeats} rounds")
    print(f"{'observations':<16} {'steps/s median (min-max)':>28} {'vs low-dim':>11}")
    for name, values in rates.items():
        med = statistics.median(values)
        print(
            f"{name:<16} {med:>12.1f} ({min(values):6.1f}-{max(values):6.1f}) {med / base:>10.2f}x"
        )
    for env in envs.values():
        env.close()


def image_policy(device: str) -> DiffusionPolicy:
    config = default_config(DIFFUSION_POLICY)
    config["observation"]["modalities"]["obs"]["low_dim"] = list(LOW_DIM_OBS_KEYS)
    config["observation"]["modalities"]["obs"]["rgb"] = ["agentview_image"]
    config["observation"]["encoder"]["rgb"] = rgb_encoder(84, 84)
    config["algo"]["ddim"]["enabled"] = True
    config["algo"]["ddpm"]["enabled"] = False
    config["algo"]["unet"].update(
        diffusion_step_embed_dim=256, down_dims=[256, 512, 1024], kernel_size=5
    )
    shapes = {"agentview_image": [3, 84, 84], "robot0_eef_pos": [6], "robot0_eef_quat": [8]}
    shapes.update({"robot0_eef_hand": [32], "object_pos": [3], "object_quat": [4]})
    draft = Checkpoint(
        path=Path("(bench)"),
        algo_name=DIFFUSION_POLICY,
        config=config,
        model={},
        env_metadata={"env_name": "lift_box"},
        shape_metadata=shape_metadata(ACTION_DIM, shapes, version="0.5", images=True),
        obs_normalization_stats=None,
        action_normalization_stats=None,
        raw={},
    )
    spec = obs_spec(draft)
    settings = diffusion_settings(config)
    sizes = config_unet_sizes(settings, obs_dim=spec.obs_dim, action_dim=ACTION_DIM)
    torch.manual_seed(0)
    nets = build_nets(sizes, obs_dim=spec.obs_dim, encoder=ObservationGroupEncoder(spec))
    return DiffusionPolicy(nets, settings, spec, device=device)


def policy_latency(device: str, repeats: int) -> None:
    policy = image_policy(device)
    params = sum(p.numel() for p in policy.nets.parameters())
    to = policy.settings.observation_horizon
    rng = np.random.default_rng(0)
    print(
        f"\nimage diffusion policy on {device}: {params / 1e6:.1f} M parameters, To {to}, "
        f"DDIM {policy.num_inference_steps} steps, one 84x84 camera (crop 76x76)"
    )
    print(f"{'batch':>5} {'ms / inference median (min-max)':>34} {'ms / row':>9}")
    for batch in (1, 16):
        inputs = StepInputs(
            rng.standard_normal((batch, to, policy.spec.lowdim_dim)).astype(np.float32),
            {"agentview_image": rng.integers(0, 256, (batch, to, 84, 84, 3), dtype=np.uint8)},
        )
        for _ in range(2):
            policy.sample_chunk(inputs)
        times = []
        for _ in range(repeats):
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            policy.sample_chunk(inputs)
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            times.append(1000 * (time.perf_counter() - t0))
        med = statistics.median(times)
        print(f"{batch:>5} {med:>16.1f} ({min(times):7.1f}-{max(times):7.1f}) {med / batch:>9.1f}")


def main() -> None:
    global ARGS
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    ARGS = parser.parse_args()
    if ARGS.threads:
        torch.set_num_threads(ARGS.threads)
    print(command_line())
    for line in machine_lines(torch.device(ARGS.device)):
        print(line)
    env_rates(ARGS.steps, ARGS.repeats)
    policy_latency(ARGS.device, ARGS.repeats)


ARGS: argparse.Namespace

if __name__ == "__main__":
    main()
