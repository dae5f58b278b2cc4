"""The GPU table: diffusion-policy chunks on a GPU by batch size, the GPU's seeded sampling
against the CPU's, and the evaluation against the physics limit with the policy on the GPU.

Run once on a machine with a GPU, from the repository root:
`MUJOCO_GL=egl python bench/bench_gpu.py [--device cuda] [--batches 1,16,64,256]
[--repeats R] [--episodes N] [--no-ratio]`
(`--device cpu --batches 1,4 --repeats 1 --episodes 4 --horizon 20` is a smoke run of the
whole script on a CPU, about a minute). Everything is printed; nothing is written.

1. **Chunks.** The bundled demo and a robomimic-size diffusion policy (down_dims
   [256, 512, 1024], randomly initialised, as `bench/bench_policy.py` builds it), DDIM 10
   steps, each loaded with `load_agent(path, device=--device)`: per batch size B, the
   median (min-max) over `--repeats` of one chunk inference (`bench_policy.timed_chunk`:
   the first action of B fresh episodes, which denoises one chunk; its result copied back
   to the host, so the GPU's work is inside the timer), after one untimed chunk; and per
   executed action and row (the chunk / Ta / B).
2. **Seeded sampling, GPU against CPU.** Both models, DDIM 10 and DDPM 100, B = 16, each
   row seeded (its noise is drawn on the CPU from the row's generator in both, so only the
   networks' arithmetic differs): the largest difference between the executed actions of
   the device's policy and the CPU's, and whether they are equal bit for bit.
3. **The ratio.** `bench/bench_limit.py` with the policy on the device (`--device`), demo
   and robomimic-size at B = 16 and the demo at B = 1, `--episodes` episodes, one repeat:
   with the lanes as they are by default (two on a GPU: one group's forward beside the
   other's env steps) and with `DEXDASH_LANES=1`, each printed as bench_limit prints it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import machine
import numpy as np
import torch
from bench_policy import (
    ROBOMIMIC_UNET,
    demo_model,
    observations,
    random_model,
    timed_chunk,
    write_variant,
)

from dexdash.policy.agents.loader import load_agent

HERE = Path(__file__).resolve().parent


def _header(device: torch.device) -> None:
    print(f"CPU        {machine.cpu_model()}, {os.cpu_count()} cores, RAM {machine.ram_gib()}")
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        print(f"GPU        {props.name}, {props.total_memory / 2**30:.1f} GiB, "
              f"compute capability {props.major}.{props.minor}")  # fmt: skip
        print(f"CUDA       {torch.version.cuda}, cuDNN {torch.backends.cudnn.version()}")
    else:
        print(f"device     {device} (no GPU measured)")
    print(f"versions   torch {machine.version('torch')}, mujoco {machine.version('mujoco')}")
    print(f"commit     {machine.commit()}")
    print(f"load avg   {machine.load_average()} (1, 5, 15 min) at start")
    print(f"command    python bench/bench_gpu.py {' '.join(sys.argv[1:])}", flush=True)


def _models(directory: Path) -> dict[str, dict[str, Path]]:
    """Model name -> scheduler -> checkpoint file."""
    models = {
        "demo": demo_model(None),
        "robomimic": random_model("robomimic", ROBOMIMIC_UNET, "random init"),
    }
    return {
        name: {s: write_variant(m, s, n, directory) for s, n in (("ddim", 10), ("ddpm", 100))}
        for name, m in models.items()
    }


def chunk_table(files: dict[str, dict[str, Path]], device: str, batches: list[int],
                repeats: int) -> None:  # fmt: skip
    rows = []
    for name, variants in files.items():
        policy, _ = load_agent(variants["ddim"], device=device, progress=False)
        ta = policy.settings.action_horizon
        for batch in batches:
            obs = observations(policy, batch)
            timed_chunk(policy, obs)  # the first: kernels chosen, memory allocated
            ms = [timed_chunk(policy, obs) * 1e3 for _ in range(repeats)]
            med = statistics.median(ms)
            rows.append([name, str(batch), f"{med:.1f} ms ({min(ms):.1f}-{max(ms):.1f})",
                         f"{med / ta:.2f} ms", f"{med / ta / batch * 1e3:.1f} us"])  # fmt: skip
    machine.section(f"one chunk on {device}, DDIM 10, median (min-max) of {repeats}")
    print(machine.table(["model", "B", "chunk", "per action", "per action and row"], rows))


def _executed(path: Path, device: str, obs: list[dict], seeds: list[int]) -> np.ndarray:
    """The Ta executed actions of each row's first chunk, (B, Ta, 46), rows seeded."""
    policy, _ = load_agent(path, device=device, progress=False)
    policy.start_episode(len(obs), seeds=seeds)
    first = policy.act_batch(obs)
    rest = [np.asarray(policy.take_queued(i)) for i in range(len(obs))]
    return np.stack([np.concatenate([first[i][None], rest[i]]) for i in range(len(obs))])


def parity_table(files: dict[str, dict[str, Path]], device: str) -> None:
    rows = []
    for name, variants in files.items():
        for scheduler, path in variants.items():
            probe, _ = load_agent(path, device="cpu", progress=False)
            obs = observations(probe, 16, seed=1)
            seeds = list(range(100, 116))
            cpu = _executed(path, "cpu", obs, seeds)
            other = _executed(path, device, obs, seeds)
            diff = float(np.abs(cpu - other).max())
            rows.append([name, scheduler, f"{diff:.3g}", str(bool(np.array_equal(cpu, other)))])
    machine.section(f"seeded sampling, {device} against cpu, B = 16: executed actions")
    print(machine.table(["model", "scheduler", "largest difference", "bit for bit"], rows))


def ratio_runs(device: str, episodes: int, horizon: int | None) -> None:
    base = [sys.executable, str(HERE / "bench_limit.py"), "--configs",
            "demo:1,demo:16,robomimic:16", "--episodes", str(episodes), "--repeats", "1",
            "--device", device, *(["--horizon", str(horizon)] if horizon else [])]  # fmt: skip
    for lanes in (None, "1"):
        env = {k: v for k, v in os.environ.items() if k != "DEXDASH_LANES"}
        if lanes is not None:
            env["DEXDASH_LANES"] = lanes
        machine.section(f"the ratio, policy on {device}, "
                        + ("lanes by default" if lanes is None else "DEXDASH_LANES=1"))  # fmt: skip
        done = subprocess.run(base, env=env, capture_output=True, text=True, check=False)
        table = done.stdout.split("\n== ", 1)
        print(table[1] if len(table) == 2 else done.stdout, end="")
        if done.returncode != 0:
            print(f"bench_limit.py failed ({done.returncode}):\n{done.stderr[-3000:]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--batches", default="1,16,64,256")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--horizon", type=int, default=None, help="every episode's (smoke)")
    parser.add_argument("--no-ratio", action="store_true", help="skip bench_limit.py")
    args = parser.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: torch sees no GPU here (torch.cuda.is_available())")
    torch.set_num_threads(1)  # as an evaluation's process runs torch
    _header(device)
    with tempfile.TemporaryDirectory() as tmp:
        files = _models(Path(tmp))
        chunk_table(files, args.device, [int(b) for b in args.batches.split(",")], args.repeats)
        parity_table(files, args.device)
    if not args.no_ratio:
        ratio_runs(args.device, args.episodes, args.horizon)


if __name__ == "__main__":
    main()
