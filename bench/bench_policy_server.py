"""Benchmark of policy servers: a policy served on loopback (`dexdash serve-policy`, a
separate process, through openpi-client) against the same policy in-process.

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_policy_server.py [--agent demo] [--episodes K]
[--horizon T] [--clients 1,4,8] [--repeats N]`.

1. Per-step time: `dexdash.evaluate` runs the same K episodes (`--episodes`, default 4;
   seeds `derive_seed(0, i)`, lift_box, `--horizon` steps, default 100, batch 1) with the
   agent in-process and with `ws://` to the server; the figure is the wall time of the
   episodes' steps (`time` of the per-episode stats) over their steps, median of
   `--repeats` rounds (default 3), in turn so both see the same load. Target for the demo:
   served at most 1.3x in-process.
2. Episodes per second with C concurrent clients (`--clients`, default 1,4,8): one eval
   process whose batch has C rows, each its own openpi-client connection sending its
   request with the others (so they arrive together), 2 x C episodes; beside it the same
   batch in-process. The server's mean batch (requests per policy call, printed by
   `serve-policy` at exit) shows the batching.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import machine

import dexdash

REPO = Path(__file__).resolve().parents[1]
_URL = re.compile(r"at (ws://127\.0\.0\.1:\d+)")
_MEAN = re.compile(r"mean batch ([\d.]+)")


class Server:
    """`dexdash serve-policy --agent AGENT --port 0` in a subprocess (one torch thread,
    as an eval worker's policy)."""

    def __init__(self, agent: str) -> None:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dexdash", "serve-policy", "--agent", agent, "--port", "0",
             "--device", "cpu"],
            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env, cwd=REPO,
        )  # fmt: skip
        self.lines: list[str] = []
        self.url = ""
        ready = threading.Event()

        def read() -> None:
            assert self.proc.stderr is not None
            for line in self.proc.stderr:
                self.lines.append(line)
                if (match := _URL.search(line)) is not None:
                    self.url = match.group(1)
                    ready.set()
            ready.set()

        threading.Thread(target=read, daemon=True).start()
        if not ready.wait(120) or not self.url:
            raise SystemExit(f"serve-policy did not start:\n{''.join(self.lines)}")

    def stop(self) -> float:
        """Stop it (Ctrl-C); the mean batch it reports."""
        import signal

        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=30)
        time.sleep(0.1)
        match = _MEAN.search("".join(self.lines))
        return float(match.group(1)) if match else float("nan")


def _eval(agent: str, *, episodes: int, batch: int) -> tuple[float, float]:
    """(seconds per step, episodes per second) of one `evaluate` call."""
    t0 = time.perf_counter()
    result = dexdash.evaluate(
        agent, n_rollouts=episodes, seed=0, env="lift_box", horizon=ARGS.horizon,
        batch_size=batch, device="cpu", progress=False,
    )  # fmt: skip
    wall_s = time.perf_counter() - t0
    rows = result.stats["episodes"]
    if any(r["exception"] for r in rows):
        raise SystemExit(f"an episode failed: {next(r['error'] for r in rows if r['error'])}")
    steps = sum(r["steps"] for r in rows)
    step_s = sum(r["seconds"] for r in rows) / steps
    return step_s, episodes / wall_s


def main() -> None:
    print(f"command    {' '.join(sys.argv)}")
    print(f"CPU        {machine.cpu_model()}, {os.cpu_count()} cores, RAM {machine.ram_gib()}")
    print(f"commit     {machine.commit()}   load avg {machine.load_average()}")
    print(f"openpi-client {machine.version('openpi-client')}, websockets "
          f"{machine.version('websockets')}")  # fmt: skip
    server = Server(ARGS.agent)
    try:
        _eval(server.url, episodes=1, batch=1)  # warm-up of both paths
        _eval(ARGS.agent, episodes=1, batch=1)
        local, served = [], []
        for _ in range(ARGS.repeats):
            local.append(_eval(ARGS.agent, episodes=ARGS.episodes, batch=1)[0])
            served.append(_eval(server.url, episodes=ARGS.episodes, batch=1)[0])
        clients = []
        for c in ARGS.clients:
            here = _eval(ARGS.agent, episodes=2 * c, batch=c)[1]
            there = _eval(server.url, episodes=2 * c, batch=c)[1]
            clients.append((c, here, there))
    finally:
        mean_batch = server.stop()
    machine.section(f"Per-step time, {ARGS.agent}, batch 1, median of {ARGS.repeats}")
    lo, sv = statistics.median(local), statistics.median(served)
    print(machine.table(
        ["path", "ms / step", "ratio"],
        [["in-process", f"{lo * 1e3:.2f}", "1.00x"],
         ["served on loopback", f"{sv * 1e3:.2f}", f"{sv / lo:.2f}x (target <= 1.3x)"]],
    ))  # fmt: skip
    machine.section(f"Episodes per second, {ARGS.agent}, C concurrent clients, 2 x C episodes")
    print(machine.table(
        ["clients", "in-process batch C", "served (C connections)", "ratio"],
        [[str(c), f"{h:.2f}", f"{t:.2f}", f"{t / h:.2f}x"] for c, h, t in clients],
    ))  # fmt: skip
    print(f"\nserver: mean batch {mean_batch:.2f} requests per policy call over the whole run")


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="demo")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--clients", type=_ints, default=[1, 4, 8])
    parser.add_argument("--repeats", type=int, default=3)
    ARGS = parser.parse_args()
    main()
