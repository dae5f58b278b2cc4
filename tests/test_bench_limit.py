"""`bench/bench_limit.py`: its timed evaluation process and the bare physics of the
episodes it recorded (counts, not timings)."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

BENCH = Path(__file__).parents[1] / "bench" / "bench_limit.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_limit", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_union_of_intervals_counts_overlaps_once(bench):
    assert bench._union_s([(0.0, 1.0), (0.5, 2.0), (3.0, 4.0), (3.2, 3.5)]) == pytest.approx(3.0)
    assert bench._union_s([]) == 0.0


def test_child_times_an_evaluation_and_its_episodes_are_stepped_again(bench, tmp_path):
    dataset, timings = tmp_path / "rollouts.hdf5", tmp_path / "timings.json"
    command = [
        sys.executable, str(BENCH), "--child", str(timings), "--", "--agent", "expert",
        "--env", "lift_box", "--n_rollouts", "2", "--horizon", "5", "--seed", "0",
        "--batch_size", "2", "--dataset_path", str(dataset), "--no_progress",
    ]  # fmt: skip
    env = dict(os.environ, DEXDASH_BENCH_LIMIT_T0=repr(time.time()))
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    report = json.loads(timings.read_text())
    assert report["startup_s"] > 0 and report["loop_s"] > 0
    assert 0 < report["physics_s"] <= report["env_step_s"]
    assert report["steps_wall_s"] <= report["env_step_s"] + 1e-9
    assert report["policy_s"] > 0 and report["recording_s"] > 0
    seconds, steps = bench.bare_physics_s(dataset)
    with h5py.File(dataset, "r") as f:
        assert steps == sum(len(f["data"][name]["actions"]) for name in f["data"]) == 10
    assert seconds > 0


def test_a_server_config_times_a_job_and_steps_its_episode_files_again(bench, tmp_path):
    bench.ARGS = argparse.Namespace(episodes=3, horizon=5, device=None)
    report = bench._serve("demo", [], 2, tmp_path)
    assert report["wall_s"] > 0 and report["bare_physics_s"] > 0
    assert report["control_steps"] == 15  # 3 episodes of the demo, 5 steps each
    with pytest.raises(SystemExit, match="demo only"):
        bench._serve("model.pth", ["--horizon", "40"], 2, tmp_path)
