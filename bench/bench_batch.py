"""Benchmark of batched evaluation (`dexdash eval --batch_size B`): episodes per second.

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_batch.py [--agents demo,robomimic] [--batches 1,4,16,32,64]
[--workers 1,2] [--episodes K] [--repeats N] [--device D] [--sim_threads auto,1]`.

For each agent and each (workers, batch size), `dexdash.evaluate` runs the same K episodes
(`--episodes`, default 64; seeds `derive_seed(0, i)`, lift_box, no video) in this process;
one warm-up run of each agent first, then `--repeats` rounds, each round running every
configuration once in turn, so all of them see the same machine load. Figures: episodes
per second over the whole call (agent loading, env building, every episode), median
(min-max) of the rounds, and the ratio to batch 1 at the same worker count. With
`--sim_threads auto,1` every configuration also runs with its batch's env steps on one
thread (`$DEXDASH_SIM_THREADS=1`) beside the default (each process's share of the cores).

Agents: `demo`, the bundled demo diffusion policy (down_dims 64/128/256, DDIM 10 steps; it
succeeds, so its episodes end early), and `robomimic`, a randomly initialised diffusion
policy of robomimic's default size (down_dims 256/512/1024, step embed 256, about 66.8 M
parameters), DDIM 10 steps, whose episodes run to `--robomimic_horizon` (default 40) steps
as it never succeeds. Targets: on a 2-core CPU the demo at batch 16 at least 2x the episodes
per second of batch 1 at the same worker count; on a GPU, the robomimic-size policy at batch
64 at least 10x batch 1. The exit status is 0 once everything was measured.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch
from bench_policy import (
    ROBOMIMIC_UNET,
    command_line,
    machine_lines,
    random_model,
    write_variant,
)

import dexdash
from dexdash.rollout.batch import SIM_THREADS_ENV


def _agent(name: str, directory: Path) -> tuple[str, int | None]:
    """The agent to evaluate and the horizon to give it (None: its own)."""
    if name == "demo":
        return "demo", None
    if name == "robomimic":
        model = random_model("robomimic-default", ROBOMIMIC_UNET, "random init")
        return str(write_variant(model, "ddim", 10, directory)), ARGS.robomimic_horizon
    raise SystemExit(f"unknown agent {name!r}: demo or robomimic")


def _run(agent: str, horizon: int | None, workers: int, batch: int, threads: str = "auto") -> float:
    if threads == "auto":
        os.environ.pop(SIM_THREADS_ENV, None)
    else:
        os.environ[SIM_THREADS_ENV] = threads
    t0 = time.perf_counter()
    result = dexdash.evaluate(
        agent, n_rollouts=ARGS.episodes, seed=0, env="lift_box", horizon=horizon,
        workers=workers, batch_size=batch, device=ARGS.device, progress=False,
    )  # fmt: skip
    assert result.plan.batch_size == min(batch, ARGS.episodes)
    return ARGS.episodes / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    global ARGS
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default="demo,robomimic")
    parser.add_argument("--batches", default="1,4,16,32,64")
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robomimic_horizon", type=int, default=40)
    parser.add_argument("--device", default=None, help="auto (default), cpu, cuda")
    parser.add_argument(
        "--sim_threads", default="auto", help="auto (default) and/or thread counts, e.g. auto,1"
    )
    ARGS = parser.parse_args(argv)
    device = torch.device(ARGS.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    print("\n".join(machine_lines(device)))
    print(f"command    {command_line()}")
    batches = [int(b) for b in ARGS.batches.split(",")]
    workers = [int(w) for w in ARGS.workers.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        for name in ARGS.agents.split(","):
            agent, horizon = _agent(name, Path(tmp))
            threads = ARGS.sim_threads.split(",")
            configs = [(w, b, t) for w in workers for b in batches for t in threads]
            _run(agent, horizon, 1, max(batches))  # warm-up: caches, first loads
            rates: dict[tuple[int, int, str], list[float]] = {c: [] for c in configs}
            for _ in range(ARGS.repeats):
                for config in configs:
                    rates[config].append(_run(agent, horizon, *config))
            print(f"\n{name}: {ARGS.episodes} episodes, device {device}, {ARGS.repeats} rounds")
            print("| workers | batch | sim threads | episodes/s, median (min-max) | vs batch 1 |")
            print("|---|---|---|---|---|")
            for w, b, t in configs:
                values = rates[(w, b, t)]
                base = statistics.median(rates[(w, batches[0], threads[0])])
                med = statistics.median(values)
                print(
                    f"| {w} | {b} | {t} | {med:.2f} ({min(values):.2f}-{max(values):.2f}) | "
                    f"{med / base:.2f}x |"
                )
            sys.stdout.flush()
    return 0


ARGS = argparse.Namespace()

if __name__ == "__main__":
    raise SystemExit(main())
