"""Benchmark of camera observations over the robot protocol: bytes and ms per observation.

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_robot_camera.py [--observations 50] [--repeats 5]`.
It prints the machine, the exact command and one table.

A real agent (`python -m dexdash robot-agent --driver sim --port 0`, its `sim` camera
source: the scene rendered on the CPU, MUJOCO_GL=egl) runs as a subprocess on loopback;
a controller connection (`AgentConnection`, what `RealBimanualEnv` speaks through) asks
for each observation in turn:

- low-dim: the robot and object keys only;
- 1 camera: plus `agentview_image` at 128 x 128;
- 2 cameras: plus `agentview_image` and `right_wrist_image` at 128 x 128;
- cloud 1000: the low-dim keys plus a 1000-point `pointcloud` from agentview's 128 x 128
  depth and color renders (`colored_pointcloud`).

For each, after a reset and 5 warm-up observations, `--repeats` runs of `--observations`
`observe` requests each (what the env's `get_observation()` sends; one round trip: the agent reads
the driver, renders, builds the cloud, encodes; the client decodes). Columns:
- bytes/obs: the obs reply's size as it travels (its msgpack encoding, which is
  deterministic, so re-encoding the decoded reply gives the same bytes);
- ms/obs: the round trip on the client's clock;
- agent ms: from the driver's reading to the reply being sent, on the agent's clock
  (`sent_s - obs_times[robot0_eef_pos]`: the rendering and the cloud);
Figures are the median over runs of each run's median, with (min-max) over runs beside them.
The exit status is 0 once everything was measured.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test helpers
from bench_env import command_line, machine_lines
from machine import load_average, section, table

from dexdash.robot.client import AgentConnection
from dexdash.robot.protocol import encode
from tests.helpers.robot import AgentProcess

OBS_DEFAULTS: dict[str, Any] = {
    "camera_names": [],
    "camera_height": 128,
    "camera_width": 128,
    "pointcloud": False,
    "pointcloud_camera": "agentview",
    "pointcloud_points": 1024,
}
CONFIGS: dict[str, dict[str, Any]] = {
    "low-dim": {},
    "1 camera 128x128": {"camera_names": ["agentview"]},
    "2 cameras 128x128": {"camera_names": ["agentview", "right_wrist"]},
    "cloud 1000 points": {"pointcloud": True, "pointcloud_points": 1000},
}
WARMUP = 5


def _fmt(values: list[float], digits: int) -> str:
    low, mid, high = min(values), statistics.median(values), max(values)
    return f"{mid:.{digits}f} ({low:.{digits}f}-{high:.{digits}f})"


def measure(address: str, kwargs: dict[str, Any], args: argparse.Namespace) -> list[str]:
    """One row: keys, bytes/obs, ms/obs and agent ms for the observation `kwargs` ask for."""
    hello = {
        "client": "bench_robot_camera",
        "task": "lift_box",
        "hand_convention": "dexcap",
        **{**OBS_DEFAULTS, **kwargs},
    }
    conn = AgentConnection.open(address, role="control", hello=hello, timeout_s=30)
    conn.start_heartbeat(float(conn.welcome["heartbeat_timeout_s"]) / 4)
    try:
        conn.request({"type": "reset", "seed": 0}, timeout_s=30)
        sizes: set[int] = set()
        keys: list[str] = []
        round_trips, agent_ms = [], []
        for run in range(args.repeats):
            run_trips, run_agent = [], []
            for i in range(WARMUP * (run == 0) + args.observations):
                t0 = time.perf_counter()
                reply = conn.request({"type": "observe"}, timeout_s=30)
                elapsed = time.perf_counter() - t0
                if run == 0 and i < WARMUP:
                    continue
                run_trips.append(elapsed * 1000)
                run_agent.append((reply["sent_s"] - reply["obs_times"]["robot0_eef_pos"]) * 1000)
                sizes.add(len(encode(reply)))
                keys = sorted(reply["obs"])
            round_trips.append(statistics.median(run_trips))
            agent_ms.append(statistics.median(run_agent))
    finally:
        conn.request({"type": "bye"}, timeout_s=5)
        conn.close()
    shown = [k for k in keys if k.endswith("_image") or k == "pointcloud"] or ["(low-dim)"]
    size = max(sizes)  # one value: the arrays have fixed shapes; the floats' msgpack width varies
    return [", ".join(shown), f"{size:,}", _fmt(round_trips, 2), _fmt(agent_ms, 2)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--observations", type=int, default=50, help="observations a run (50)")
    parser.add_argument("--repeats", type=int, default=5, help="runs per observation (5)")
    args = parser.parse_args(argv)
    print("\n".join(machine_lines()))
    print(f"command    {command_line()}")
    agent = AgentProcess()
    try:
        section(f"observations over loopback (load average {load_average()})")
        rows = [[name, *measure(agent.address, kwargs, args)] for name, kwargs in CONFIGS.items()]
    finally:
        assert agent.stop() == 0, agent.log
    print(table(["observation", "camera keys", "bytes/obs", "ms/obs", "agent ms"], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
