"""What a fresh diffusion policy's first chunks cost: the run-up to its UNet's trace.

Run from the repository root:
`python bench/bench_first_chunks.py [--chunks N] [--batches 1,16] [--repeats R]`.

A policy traces its UNet on the CPU after its first few chunks
(`DiffusionPolicy.trace_after_chunks`); until then, and for making the trace, it pays more
per chunk than later. This loads the bundled demo policy (`load_agent("demo")`, one torch
thread) and, per batch size B, times its first `--chunks` chunks (`sample_chunk` on fixed
random histories, one seeded generator per row), once per repeat with a policy loaded
afresh; one policy runs untimed first, so that what the process pays once (oneDNN's kernels)
is not counted. It prints, per B, the median over the repeats of the total and of the
first three chunks, and the steady chunk (the median of the last ten): the run-up is the
total less `N` steady chunks. Run it in two checkouts with `bench/side_by_side.py` to
compare them.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import machine
import numpy as np
import torch

from dexdash.policy.agents.loader import load_agent


def first_chunks(batch: int, chunks: int) -> list[float]:
    """Seconds of each of a fresh demo policy's first `chunks` chunks of `batch` rows."""
    policy, _ = load_agent("demo", progress=False)
    rng = np.random.default_rng(0)
    history = rng.standard_normal((batch, 2, policy.spec.obs_dim)).astype(np.float32)
    seconds = []
    for _ in range(chunks):
        generators = [torch.Generator().manual_seed(i) for i in range(batch)]
        t = time.perf_counter()
        policy.sample_chunk(history, generators=generators)
        seconds.append(time.perf_counter() - t)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chunks", type=int, default=40)
    parser.add_argument("--batches", default="1,16")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"CPU        {machine.cpu_model()}, {os.cpu_count()} cores, RAM {machine.ram_gib()}")
    print(f"versions   torch {machine.version('torch')}, one torch thread")
    print(f"commit     {machine.commit()}")
    print(f"load avg   {machine.load_average()} (1, 5, 15 min) at start")
    print(f"command    python bench/bench_first_chunks.py {' '.join(sys.argv[1:])}")
    first_chunks(1, 4)
    rows = []
    for batch in (int(b) for b in args.batches.split(",")):
        runs = [first_chunks(batch, args.chunks) for _ in range(args.repeats)]
        total = statistics.median(sum(r) for r in runs)
        steady = statistics.median(statistics.median(r[-10:]) for r in runs)
        rows.append([
            str(batch), f"{total:.3f} s", f"{statistics.median(sum(r[:3]) for r in runs):.3f} s",
            f"{steady * 1e3:.1f} ms", f"{total - args.chunks * steady:.3f} s",
        ])  # fmt: skip
    machine.section(f"{args.chunks} chunks of a fresh demo policy, medians of {args.repeats}")
    header = ["B", "total", "first 3 chunks", "steady chunk", "run-up (total - N x steady)"]
    print(machine.table(header, rows))


if __name__ == "__main__":
    main()
