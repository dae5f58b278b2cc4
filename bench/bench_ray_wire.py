"""Benchmark of what crosses the network per episode on a Ray cluster (`--backend ray`).

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_ray_wire.py [--episodes 5] [--horizon 200]`.
It prints the machine, the exact command and one table.

A real `EpisodeActor` (`dexdash.jobs.ray_actor`) on a local Ray instance loads a job of the
scripted expert on lift_box, then runs episodes one by one as a server's worker asks for
them; every message of its `run` stream (`dexdash.jobs.ray_wire`) is read here and its size
taken as Ray serialises it (`ray.cloudpickle`, protocol 5, out-of-band buffers counted:
the bytes an object of that size takes between nodes, less Ray's framing). Configurations:

- low-dim: stats and trajectory arrays (states, actions, rewards, dones), no video;
- + obs: the same with the observations recorded (`--dataset_obs`: what the HDF5 holds);
- + video: with the episode's video (agentview 512 x 512, every 5th step, H.264 at 20 fps,
  the `dexdash eval` defaults), its bytes in the same message;
- + viewer: low-dim with the live viewer on (pose datagrams at 30 Hz, relayed in the stream).

Columns: outcome bytes (the `Finished` message), viewer bytes (the `Frames` messages), total
bytes per episode (both, and the server's request for the episode), and steps. Sent once per
job and not per episode: the plan (`load`), and an agent file when the agent names one (its
size: a checkpoint or dataset is shipped once per job into Ray's object store, fetched once
per node). Figures: the median over `--episodes` episodes (seeds `derive_seed(7, i)`) after
one warm-up episode, with (min-max) beside it.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import logging
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_env import command_line, machine_lines
from machine import load_average, section, table

from dexdash.contract import DEXDASH_ENV_TYPE
from dexdash.jobs.ray_actor import ACTOR_CONCURRENCY, EpisodeActor
from dexdash.jobs.ray_wire import Finished, Frames
from dexdash.rollout.plan import RunPlan, VideoPlan

ENV_ARGS = {"env_name": "lift_box", "type": DEXDASH_ENV_TYPE, "env_kwargs": {}}
CONFIGS: dict[str, dict[str, Any]] = {
    "low-dim": {},
    "+ obs": {"record_obs": True},
    "+ video": {"video": VideoPlan(("agentview",), 512, 512, 20.0), "video_skip": 5},
    "+ viewer": {"viewer": True},
}


def wire_bytes(ray: Any, value: object) -> int:
    return len(ray.cloudpickle.dumps(value, protocol=5))


def spread(values: Sequence[float]) -> str:
    return f"{statistics.median(values):,.0f} ({min(values):,.0f}-{max(values):,.0f})"


def measure(ray: Any, name: str, config: dict[str, Any], args: argparse.Namespace) -> list[str]:
    options = dict(config)
    viewer = bool(options.pop("viewer", False))
    plan = RunPlan(
        agent="expert", algo_name="expert", env_args=ENV_ARGS, horizon=args.horizon, seed=7,
        n_rollouts=args.episodes + 1, **options,
    )  # fmt: skip
    actor = (
        ray.remote(EpisodeActor)
        .options(num_cpus=1, max_concurrency=ACTOR_CONCURRENCY)
        .remote(f"bench-{name}", viewer)
    )
    job_id = f"bench-{name.strip('+ ')}"
    ray.get(actor.load.remote(job_id, plan, None))
    outcome_bytes, frame_bytes, total_bytes, steps = [], [], [], []
    for index in range(args.episodes + 1):
        request = wire_bytes(ray, (index, job_id, index))
        outcome = frames = 0
        length = 0
        for ref in actor.run.remote(index, job_id, index):
            message = ray.get(ref)
            if isinstance(message, Finished):
                outcome += wire_bytes(ray, message)
                length = message.outcome.result.stats.horizon  # the steps it ran
            elif isinstance(message, Frames):
                frames += wire_bytes(ray, message)
        if index == 0:
            continue  # the warm-up
        outcome_bytes.append(outcome)
        frame_bytes.append(frames)
        total_bytes.append(outcome + frames + request)
        steps.append(length)
    ray.kill(actor)
    return [
        name,
        spread(outcome_bytes),
        spread(frame_bytes),
        spread(total_bytes),
        spread(steps),
        f"{wire_bytes(ray, plan):,}",
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5, help="measured episodes per config")
    parser.add_argument("--horizon", type=int, default=200, help="control steps at most")
    args = parser.parse_args(argv)
    import ray

    print("\n".join(machine_lines()))
    print(f"ray        {ray.__version__}")
    print(f"command    {command_line()}")
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    try:
        rows = [measure(ray, name, config, args) for name, config in CONFIGS.items()]
    finally:
        ray.shutdown()
    section(f"bytes per episode, actor to server (load average {load_average()})")
    header = ["config", "outcome bytes", "viewer bytes", "total bytes", "steps", "plan (once)"]
    print(table(header, rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
