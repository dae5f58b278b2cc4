"""Benchmark of diffusion-policy inference: latency per action chunk on this machine's CPU.

Run from the repository root:
`python bench/bench_policy.py [--quick] [--repeats N] [--threads N] [--device D] [--demo PATH]
[--profile | --no-profile]`. It prints the machine, the exact command, the parameter count of
each model and one table, then the target verdict.

Models (both built and loaded through dexdash's own checkpoint path):

- the bundled demo policy: `--demo PATH` when given, else `load_agent("demo")`. When neither
  loads, a randomly initialised network of the size the demo uses (down_dims [64, 128, 256],
  diffusion_step_embed_dim 128, To 2, Ta 8, Tp 16) stands in, and the output says so;
  latency does not depend on the weights' values.
- the robomimic default size (down_dims [256, 512, 1024], diffusion_step_embed_dim 256, the
  same horizons), randomly initialised (seed 0).

Every model is written with `save_checkpoint` into a temporary directory, once per scheduler:
its config with DDIM (10 steps) or DDPM (100 steps) enabled, the weights stored as both
`model["nets"]` and `model["ema"]`, normalisation stats for the five low-dim observation keys
of the env (robot0_eef_pos 6, robot0_eef_quat 8, robot0_eef_hand 32, object_pos 3,
object_quat 4; 53 features) and the 46 action dims. A random-init model gets random but
plausible stats; the demo keeps its own stats and weights. Each file is then opened with
`load_agent(path, device=..., dp_eval_steps=K)`, so what runs is the real rollout policy:
safe loading, EMA weights, the scheduler the config enables.

What one timed sample is: `policy.start_episode(B)` (outside the timer), then the first
`policy(obs)` (B = 1) or `policy.act_batch([obs] * B)` (B = 16), timed with
`time.perf_counter`. That call is the one that refills the action queue: per row the
observation's features are flattened and normalised and the history filled (To frames), the
noise drawn, K UNet + scheduler steps run on the (B, Tp, 46) chunk, Ta actions unnormalised
and queued, and the first popped. After the timer the script checks that exactly one
inference ran and that the next Ta - 1 calls come from the queue without inferring.

Each cell (model x scheduler x batch) gets one untimed warm-up call, then `--repeats` timed
calls; the table gives the median with (min-max). "ms / action" is the chunk latency / Ta:
the cost of one executed control step of the B episodes (the whole batch steps together);
"ms / action / row" divides that by B as well.

Target: the bundled model, DDIM 10 steps, batch 1: at most 5 ms per executed action. When
it is missed (or with `--profile`) the script profiles that cell: the share of the UNet
forwards, the scheduler steps and everything else in a chunk (each timed alone with the
same inputs), torch.profiler's operators by self CPU time, and the same cell at 1 thread.

`--threads N` calls `torch.set_num_threads(N)`; without it torch's default stays (printed).
`--quick` (a smoke run of about 20 s): 2 repeats, and the robomimic-size DDPM-100 cells are
skipped. The exit status is 0 once everything was measured, whether or not the target was
met.
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import io
import os
import platform
import pstats
import shlex
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import machine
import numpy as np
import torch

from dexdash.contract import (
    ACTION_DIM,
    DEXDASH_ENV_TYPE,
    OBS_EEF_HAND,
    OBS_EEF_POS,
    OBS_EEF_QUAT,
    OBS_OBJECT_POS,
    OBS_OBJECT_QUAT,
)
from dexdash.errors import CheckpointError
from dexdash.policy.agents.loader import load_agent
from dexdash.policy.algos import DIFFUSION_POLICY, default_config
from dexdash.policy.algos.diffusion_policy.config import config_unet_sizes
from dexdash.policy.algos.diffusion_policy.policy import (
    DiffusionPolicy,
    build_nets,
    diffusion_settings,
)
from dexdash.policy.checkpoint import config as cfg
from dexdash.policy.checkpoint.file import Checkpoint, load_checkpoint, save_checkpoint

OBS_DIMS = {
    OBS_EEF_POS: 6,
    OBS_EEF_QUAT: 8,
    OBS_EEF_HAND: 32,
    OBS_OBJECT_POS: 3,
    OBS_OBJECT_QUAT: 4,
}
DEMO_UNET = {"down_dims": [64, 128, 256], "diffusion_step_embed_dim": 128}
ROBOMIMIC_UNET = {"down_dims": [256, 512, 1024], "diffusion_step_embed_dim": 256}
HORIZON = {"observation_horizon": 2, "action_horizon": 8, "prediction_horizon": 16}
SCHEDULES = (("ddim", 10), ("ddpm", 100))
BATCHES = (1, 16)
TARGET_MS_PER_ACTION = 5.0


# -- machine ------------------------------------------------------------------------------


def machine_lines(device: torch.device) -> list[str]:
    cores = os.cpu_count()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else cores
    if torch.cuda.is_available():
        gpu = f"{torch.cuda.get_device_name(0)} (CUDA {torch.version.cuda})"
    else:
        gpu = "none: no GPU was lent to this work (torch.cuda.is_available() is False)"
    return [
        f"CPU        {machine.cpu_model()}, {cores} cores ({usable} usable), "
        f"RAM {machine.ram_gib()}",
        f"GPU        {gpu}",
        f"OS         {platform.platform()}",
        f"Python     {platform.python_version()}  torch {torch.__version__}  "
        f"diffusers {machine.version('diffusers')}  numpy {np.__version__}",
        f"threads    torch intra-op {torch.get_num_threads()}, inter-op "
        f"{torch.get_num_interop_threads()}; device {device}",
        f"commit     {machine.commit()}",
        f"load avg   {machine.load_average()} (1, 5, 15 min) at start",
    ]


def command_line() -> str:
    return shlex.join(["python", *sys.argv])


# -- models -------------------------------------------------------------------------------


@dataclass
class Model:
    """A network to measure: its label, where it came from, and its checkpoint contents."""

    name: str
    origin: str
    config: dict[str, Any]
    model: dict[str, Any]
    env_metadata: dict[str, Any]
    shape_metadata: dict[str, Any]
    obs_stats: dict[str, Any] | None
    action_stats: dict[str, Any] | None
    file_bytes: int | None = None


def _shape_metadata() -> dict[str, Any]:
    return {
        "ac_dim": ACTION_DIM,
        "all_shapes": {k: [d] for k, d in OBS_DIMS.items()},
        "all_obs_keys": list(OBS_DIMS),
        "use_images": False,
    }


def random_model(name: str, unet: dict[str, Any], origin: str, *, seed: int = 0) -> Model:
    """A randomly initialised diffusion policy of `unet` size, with plausible stats."""
    config = cfg.merge(
        default_config(DIFFUSION_POLICY),
        {"algo": {"unet": unet, "horizon": HORIZON}},
    )
    config["observation"]["modalities"]["obs"]["low_dim"] = list(OBS_DIMS)
    torch.manual_seed(seed)
    settings = diffusion_settings(config)
    obs_dim = sum(OBS_DIMS.values())
    sizes = config_unet_sizes(settings, obs_dim=obs_dim, action_dim=ACTION_DIM)
    nets = build_nets(sizes, obs_dim=obs_dim)
    state = {k: v.detach().clone() for k, v in nets.state_dict().items()}
    rng = np.random.default_rng(seed)
    obs_stats = {
        k: {
            "mean": rng.normal(0.0, 0.3, (1, d)).tolist(),
            "std": rng.uniform(0.05, 0.5, (1, d)).tolist(),
        }
        for k, d in OBS_DIMS.items()
    }
    low = rng.uniform(-1.0, 0.0, (1, ACTION_DIM))
    high = low + rng.uniform(0.1, 1.5, (1, ACTION_DIM))
    action_stats = {
        cfg.ACTION_KEY: {
            "offset": ((high + low) / 2).tolist(),
            "scale": ((high - low) / 2).tolist(),
        }
    }
    return Model(
        name=name,
        origin=origin,
        config=config,
        # The same tensors twice: torch.save stores them once; the EMA copy is what loads.
        model={"nets": state, "ema": state},
        env_metadata={"env_name": "lift_box", "type": DEXDASH_ENV_TYPE, "env_kwargs": {}},
        shape_metadata=_shape_metadata(),
        obs_stats=obs_stats,
        action_stats=action_stats,
    )


def _from_checkpoint(name: str, ckpt: Checkpoint, origin: str) -> Model:
    if ckpt.algo_name != DIFFUSION_POLICY:
        raise CheckpointError(ckpt.path, f"is a {ckpt.algo_name} checkpoint, not diffusion_policy")
    return Model(
        name=name,
        origin=origin,
        config=ckpt.config,
        model=ckpt.model,
        env_metadata=ckpt.env_metadata,
        shape_metadata=ckpt.shape_metadata,
        obs_stats=ckpt.obs_normalization_stats,
        action_stats=ckpt.action_normalization_stats,
        file_bytes=ckpt.path.stat().st_size,
    )


def demo_model(path: str | None) -> Model:
    """The bundled demo: `--demo PATH`, else `load_agent("demo")`, else a same-size stand-in."""
    if path is not None:
        return _from_checkpoint("demo", load_checkpoint(path), f"checkpoint {path}")
    try:
        _, info = load_agent("demo", device="cpu")
    except CheckpointError as exc:
        reason = str(exc).split(";")[0]
        return random_model(
            "demo-size",
            DEMO_UNET,
            "STAND-IN: the bundled demo did not load (load_agent('demo'): "
            f"{reason}); a randomly initialised network of the demo's size "
            "(down_dims [64, 128, 256], step embed 128, To 2, Ta 8, Tp 16) is measured instead",
        )
    if info.path is None:
        raise CheckpointError("demo", "load_agent('demo') gave no checkpoint file")
    return _from_checkpoint("demo", load_checkpoint(info.path), f"load_agent('demo'): {info.path}")


def write_variant(model: Model, scheduler: str, steps: int, directory: Path) -> Path:
    """The model's checkpoint with only `scheduler` enabled, at `steps` inference steps."""
    config = copy.deepcopy(model.config)
    algo = config.setdefault("algo", {})
    for kind in ("ddpm", "ddim"):
        algo.setdefault(kind, {})["enabled"] = kind == scheduler
    algo[scheduler]["num_inference_timesteps"] = steps
    return save_checkpoint(
        directory / f"{model.name}_{scheduler}{steps}.pth",
        algo_name=DIFFUSION_POLICY,
        config=config,
        model=model.model,
        env_metadata=model.env_metadata,
        shape_metadata=model.shape_metadata,
        obs_normalization_stats=model.obs_stats,
        action_normalization_stats=model.action_stats,
    )


# -- timing -------------------------------------------------------------------------------


def observations(policy: DiffusionPolicy, batch: int, seed: int = 0) -> list[dict[str, Any]]:
    """`batch` observation dicts with the policy's keys and sizes (unit quaternions)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(batch):
        obs = {}
        for key in policy.spec.obs_keys:
            value = rng.normal(0.0, 0.3, policy.spec.obs_dims[key])
            if "quat" in key:
                value = (
                    value.reshape(-1, 4) / np.linalg.norm(value.reshape(-1, 4), axis=1)[:, None]
                ).reshape(-1)
            obs[key] = value
        out.append(obs)
    return out


def chunk_call(policy: DiffusionPolicy, obs_list: list[dict[str, Any]]) -> Callable[[], None]:
    """The timed call: the first action of fresh episodes, which runs one chunk inference."""
    if len(obs_list) == 1:
        obs = obs_list[0]
        return lambda: policy(obs)
    return lambda: policy.act_batch(obs_list)


def timed_chunk(policy: DiffusionPolicy, obs_list: list[dict[str, Any]]) -> float:
    """Seconds of one chunk inference; checks it is exactly one and that Ta actions queue."""
    call = chunk_call(policy, obs_list)
    policy.start_episode(len(obs_list))
    before = policy.inference_count
    t0 = time.perf_counter()
    call()
    seconds = time.perf_counter() - t0
    if policy.inference_count != before + 1:
        raise AssertionError(f"expected 1 inference, got {policy.inference_count - before}")
    for _ in range(policy.settings.action_horizon - 1):
        call()
    if policy.inference_count != before + 1:
        raise AssertionError("the queued actions ran out before Ta actions were executed")
    return seconds


@dataclass
class Cell:
    model: str
    params: int
    scheduler: str
    steps: int
    batch: int
    ta: int
    times_ms: list[float]
    warmup_ms: float

    @property
    def median(self) -> float:
        return statistics.median(self.times_ms)

    def spread(self, scale: float = 1.0) -> str:
        return f"{min(self.times_ms) / scale:.1f}-{max(self.times_ms) / scale:.1f}"


def measure(policy: DiffusionPolicy, batch: int, repeats: int) -> tuple[list[float], float]:
    obs_list = observations(policy, batch)
    warmup = timed_chunk(policy, obs_list) * 1e3
    return [timed_chunk(policy, obs_list) * 1e3 for _ in range(repeats)], warmup


def n_params(policy: DiffusionPolicy) -> int:
    return sum(p.numel() for p in policy.nets.parameters())


# -- profile ------------------------------------------------------------------------------


def profile_cell(policy: DiffusionPolicy, repeats: int) -> None:
    """Where the time of one chunk goes: UNet forwards, scheduler steps, the rest."""
    obs_list = observations(policy, 1)
    net = policy.noise_pred_net
    s = policy.settings
    sample = torch.randn(1, s.prediction_horizon, ACTION_DIM, device=policy.device)
    cond = torch.randn(1, s.observation_horizon * policy.spec.obs_dim, device=policy.device)
    timesteps = list(policy.scheduler.timesteps)
    scheduler = copy.deepcopy(policy.scheduler)

    def unet_all() -> None:
        with torch.no_grad():
            for t in timesteps:
                net(sample=sample, timestep=t, global_cond=cond)

    def sched_all() -> None:
        x = sample
        for t in timesteps:
            x = scheduler.step(model_output=sample, timestep=t, sample=x).prev_sample

    def seconds(fn: Callable[[], None]) -> float:
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    # Interleaved, so the machine's load falls on the three alike.
    unet_all(), sched_all(), timed_chunk(policy, obs_list)
    runs = max(repeats, 7)
    chunks, unets, scheds = [], [], []
    for _ in range(runs):
        chunks.append(timed_chunk(policy, obs_list) * 1e3)
        unets.append(seconds(unet_all) * 1e3)
        scheds.append(seconds(sched_all) * 1e3)
    chunk, unet_ms, sched_ms = map(statistics.median, (chunks, unets, scheds))
    k = len(timesteps)
    print(
        f"\nProfile: the target cell ({k}-step chunk, batch 1, {torch.get_num_threads()} "
        f"thread(s)); median (min) of {runs} interleaved runs"
    )
    print(f"  whole chunk (the timed call)        {chunk:7.2f} ms ({min(chunks):.2f})")
    print(
        f"  {k} UNet forwards alone              {unet_ms:7.2f} ms ({min(unets):.2f}); "
        f"{unet_ms / k:.2f} ms per forward"
    )
    print(
        f"  {k} scheduler.step alone             {sched_ms:7.2f} ms ({min(scheds):.2f}); "
        f"{sched_ms / k:.3f} ms per step"
    )
    print(
        f"  the rest (obs, noise, unnormalise)  {chunk - unet_ms - sched_ms:7.2f} ms "
        f"({min(chunks) - min(unets) - min(scheds):.2f}) (a difference: noise when small)"
    )

    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        for _ in range(3):
            timed_chunk(policy, obs_list)
    events = prof.key_averages()
    total_self = sum(e.self_cpu_time_total for e in events) / 3 / 1e3
    print(
        f"\n  torch.profiler, 3 chunks: operators' self CPU time {total_self:.2f} ms per chunk "
        "(profiler overhead included); top operators:"
    )
    table = events.table(sort_by="self_cpu_time_total", row_limit=12, max_name_column_width=36)
    print("\n".join("  " + line for line in table.splitlines()))

    stats_out = io.StringIO()
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(3):
        timed_chunk(policy, obs_list)
    profiler.disable()
    pstats.Stats(profiler, stream=stats_out).sort_stats("tottime").print_stats(12)
    lines = [ln for ln in stats_out.getvalue().splitlines() if ln.strip()]
    start = next((i for i, ln in enumerate(lines) if "ncalls" in ln), 0)
    print("\n  cProfile, 3 chunks, by own time (Python-level calls):")
    print("\n".join("  " + ln for ln in lines[start : start + 13]))

    if torch.get_num_threads() != 1:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            one = statistics.median(timed_chunk(policy, obs_list) for _ in range(runs)) * 1e3
        finally:
            torch.set_num_threads(threads)
        print(
            f"\n  the same chunk at 1 thread: {one:.2f} ms ({one / s.action_horizon:.2f} ms / "
            f"action) vs {chunk:.2f} ms at {threads} threads"
        )


# -- main ---------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 repeats, no robomimic DDPM-100")
    parser.add_argument("--repeats", type=int, default=None, help="timed calls per cell (5)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--demo", default=None, help="the demo checkpoint (else load_agent)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--profile", action="store_true", help="always profile the target cell")
    group.add_argument("--no-profile", action="store_true", help="never profile")
    args = parser.parse_args(argv)
    repeats = args.repeats if args.repeats is not None else (2 if args.quick else 5)
    if repeats < 1:
        parser.error("--repeats must be >= 1")
    if args.threads is not None:
        if args.threads < 1:
            parser.error("--threads must be >= 1")
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    started = time.perf_counter()

    print("bench_policy: diffusion-policy inference latency per action chunk")
    for line in machine_lines(device):
        print(line)
    print("command    " + command_line())
    threads_note = "set by --threads" if args.threads is not None else "torch's default"
    print(f"torch threads: {torch.get_num_threads()} ({threads_note})")
    if device.type != "cuda":
        print("No GPU was lent to this work, so there is no GPU table.")
    print(
        "timed: the first policy(obs) (batch 1) / policy.act_batch(obs_list) (batch 16) after "
        "start_episode(B), i.e. one full chunk inference (features + normalisation, obs "
        "history, noise, K UNet + scheduler steps, unnormalise Ta actions, queue)"
    )
    load1, cores = os.getloadavg()[0], os.cpu_count() or 1
    if torch.get_num_threads() > 1 and load1 >= cores - 0.5:
        print(
            f"WARNING: load average {load1:.1f} on {cores} cores with {torch.get_num_threads()} "
            "torch threads: when other processes hold the cores, torch's threads wait on each "
            "other at every operator and latency can rise 100x; compare with --threads 1"
        )

    models = [
        demo_model(args.demo),
        random_model("robomimic-default", ROBOMIMIC_UNET, "random init, robomimic default size"),
    ]
    cells: list[Cell] = []
    target_policy: DiffusionPolicy | None = None
    with tempfile.TemporaryDirectory(prefix="bench_policy_") as tmp:
        for model in models:
            print(f"\nmodel {model.name}: {model.origin}")
            if model.file_bytes is not None:
                print(f"  checkpoint file {model.file_bytes / 2**20:.1f} MiB")
            for scheduler, steps in SCHEDULES:
                if args.quick and model.name == "robomimic-default" and scheduler == "ddpm":
                    print(f"  {scheduler} {steps}: skipped (--quick)")
                    continue
                path = write_variant(model, scheduler, steps, Path(tmp))
                policy, _ = load_agent(path, device=device, dp_eval_steps=steps)
                assert isinstance(policy, DiffusionPolicy)
                assert policy.settings.scheduler == scheduler
                assert policy.num_inference_steps == steps, policy.num_inference_steps
                params = n_params(policy)
                for batch in BATCHES:
                    times, warm = measure(policy, batch, repeats)
                    cell = Cell(
                        model.name,
                        params,
                        scheduler,
                        steps,
                        batch,
                        policy.settings.action_horizon,
                        times,
                        warm,
                    )
                    cells.append(cell)
                    print(
                        f"  {type(policy.scheduler).__name__} {steps} steps, batch {batch:2d}: "
                        f"{cell.median:9.1f} ms / chunk ({cell.spread()}), warm-up {warm:.1f} ms"
                    )
                if model is models[0] and scheduler == "ddim":
                    target_policy = policy
                path.unlink()
            print(f"  parameters: {params:,}")

    print(
        f"\nLatency per action chunk, device {device}, {torch.get_num_threads()} torch "
        f"thread(s); median of {repeats} timed calls after 1 warm-up (min-max)"
    )
    header = (
        "| model | params | scheduler | steps | batch | ms / chunk | ms / action (chunk / Ta) "
        "| ms / action / row | ms / denoising step |"
    )
    print(header)
    print("|" + "---|" * header.count(" | ") + "---|")
    for c in cells:
        print(
            f"| {c.model} | {c.params / 1e6:.2f} M | {c.scheduler.upper()} | {c.steps} | {c.batch} "
            f"| {c.median:.1f} ({c.spread()}) | {c.median / c.ta:.2f} ({c.spread(c.ta)}) "
            f"| {c.median / c.ta / c.batch:.3f} | {c.median / c.steps:.2f} |"
        )

    target = next(
        c for c in cells if c.model == models[0].name and c.scheduler == "ddim" and c.batch == 1
    )
    per_action = target.median / target.ta
    met = per_action <= TARGET_MS_PER_ACTION
    print(
        f"\nTarget: {target.model} model, DDIM {target.steps}, batch 1: at most "
        f"{TARGET_MS_PER_ACTION:g} ms per executed action; measured {per_action:.2f} ms "
        f"({target.spread(target.ta)}) -> {'MET' if met else 'MISSED'}"
    )
    if models[0].name != "demo":
        print("(measured on the stand-in of the demo's size, not the bundled checkpoint)")
    if target_policy is not None and (
        args.profile or (not met and not args.no_profile and not args.quick)
    ):
        profile_cell(target_policy, repeats)
    print(
        f"\nload avg at end {machine.load_average()}; total {time.perf_counter() - started:.0f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
