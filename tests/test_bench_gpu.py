"""`bench/bench_gpu.py`, the script a machine with a GPU runs once: it runs through on the
CPU (counts and equalities, not timings), so that it is ready when a GPU is lent."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).parents[1] / "bench" / "bench_gpu.py"


def test_the_gpu_table_runs_through_on_the_cpu():
    command = [sys.executable, str(BENCH), "--device", "cpu", "--batches", "1,2",
               "--repeats", "1", "--no-ratio"]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(BENCH.parents[1]))
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    out = done.stdout
    assert "== one chunk on cpu, DDIM 10" in out
    chunks = [line.split() for line in out.splitlines() if line.startswith(("demo ", "robomimic "))]
    assert [(c[0], c[1]) for c in chunks[:4]] == [
        ("demo", "1"), ("demo", "2"), ("robomimic", "1"), ("robomimic", "2"),
    ]  # fmt: skip
    # Two policies loaded from one file, rows seeded alike: the same actions, bit for bit.
    assert [(c[0], c[1], c[2], c[3]) for c in chunks[4:]] == [
        ("demo", "ddim", "0", "True"), ("demo", "ddpm", "0", "True"),
        ("robomimic", "ddim", "0", "True"), ("robomimic", "ddpm", "0", "True"),
    ]  # fmt: skip


def test_a_gpu_that_is_not_there_is_said_so():
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    done = subprocess.run([sys.executable, str(BENCH), "--no-ratio"], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode != 0 and "torch sees no GPU here" in done.stderr
