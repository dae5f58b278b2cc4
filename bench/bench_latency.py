"""The bundled demo's success and stalled steps against the policy's latency.

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_latency.py [--episodes K] [--latencies 0 100 200 400]`.
It prints the machine, the exact command and one row per latency: the demo diffusion policy
(`agent="demo"`, its checkpoint's env and horizon) evaluated on K episodes (default 20,
seeds `derive_seed(0, i)`, the same at every latency) under the timing model
`{"latency_ms": L}` (`dexdash.rollout.timing`: while the policy thinks the robot runs the
rest of its chunk, then holds). Each row has the success count with its Wilson 95%
interval, the stalled steps and late chunks per episode (means) and the mean episode length.

These are counts, not timings: the same command prints the same table on any machine (the
episodes are seeded, the latency is simulated), so one small run is its record.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_env import command_line, machine_lines
from machine import table

import dexdash


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20, help="episodes per latency")
    parser.add_argument(
        "--latencies", type=float, nargs="+", default=[0, 100, 200, 400], metavar="MS"
    )
    parser.add_argument("--workers", type=int, default=1, help="dexdash eval --workers")
    args = parser.parse_args(argv)
    for line in machine_lines():
        print(line)
    print(f"command: {command_line()}", flush=True)
    rows = []
    for latency_ms in args.latencies:
        result = dexdash.evaluate(
            "demo", n_rollouts=args.episodes, seed=0, workers=args.workers, progress=False,
            timing={"latency_ms": latency_ms},
        )  # fmt: skip
        stats = result.stats
        lo, hi = stats["Success_Rate_CI95"]
        rows.append([
            f"{latency_ms:g}",
            f"{stats['Num_Success']}/{stats['Num_Episode']}",
            f"{100 * lo:.0f}-{100 * hi:.0f}%",
            f"{stats['Stalled_Steps']:.1f}",
            f"{stats['Late_Chunks']:.1f}",
            f"{stats['Horizon']:.1f}",
        ])  # fmt: skip
        print(f"latency {latency_ms:g} ms: {rows[-1][1]} successes", flush=True)
    header = ["latency (ms)", "success", "95% interval", "stalled steps", "late chunks", "steps"]
    print()
    print(table(header, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
