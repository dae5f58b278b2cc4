"""What loading a policy costs a fresh process: the start-up every `dexdash eval` and every
spawned worker pays before its first step.

Run from the repository root:
`python bench/bench_load.py [--agents demo,lerobot_diffusion,lerobot_act] [--repeats R]`
(or through `bench/side_by_side.py`, which points PYTHONPATH at each checkout).

Each agent is loaded `--repeats` times, each time in a new interpreter (`python -c`, the
code of PYTHONPATH, else of this checkout): dexdash's loader imported, then
`load_agent(agent, device="cpu")`, timed in the child from before the import to the policy
built (the interpreter's own start is not counted). It prints, per
agent, the median (min-max) of those seconds and which heavy packages the load imported.
Agents: `demo` (the bundled diffusion policy), `lerobot_diffusion` and `lerobot_act` (the
LeRobot policy folders of `tests/fixtures/lerobot/policies`, made by LeRobot 0.4.4).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import machine

ROOT = Path(__file__).resolve().parents[1]
AGENTS = {
    "demo": "demo",
    "lerobot_diffusion": str(ROOT / "tests/fixtures/lerobot/policies/diffusion"),
    "lerobot_act": str(ROOT / "tests/fixtures/lerobot/policies/act"),
}
HEAVY = ("torch", "diffusers", "h5py", "mujoco", "fastapi", "viser")

CHILD = """
import json, sys, time
t = time.perf_counter()
from dexdash.policy.agents.loader import load_agent
load_agent({agent!r}, device="cpu", progress=False)
seconds = time.perf_counter() - t
print(json.dumps({{"s": seconds, "imported": [m for m in {heavy!r} if m in sys.modules]}}))
"""


def load_once(agent: str) -> dict:
    # The code measured: PYTHONPATH's (as `side_by_side.py` sets it), else this checkout's;
    # the child runs elsewhere, since `python -c` puts its working directory first.
    env = dict(os.environ)
    env.setdefault("PYTHONPATH", str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", CHILD.format(agent=agent, heavy=HEAVY)],
        capture_output=True, text=True, check=True, cwd=tempfile.gettempdir(), env=env,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default=",".join(AGENTS))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"CPU        {machine.cpu_model()}, {os.cpu_count()} cores, RAM {machine.ram_gib()}")
    print(f"versions   torch {machine.version('torch')}, mujoco {machine.version('mujoco')}")
    print(f"commit     {machine.commit()}")
    print(f"load avg   {machine.load_average()} (1, 5, 15 min) at start")
    print(f"command    python bench/bench_load.py {' '.join(sys.argv[1:])}")
    rows = []
    for name in args.agents.split(","):
        runs = [load_once(AGENTS[name]) for _ in range(args.repeats)]
        seconds = [r["s"] for r in runs]
        rows.append([
            name, f"{statistics.median(seconds):.2f} s",
            f"{min(seconds):.2f}-{max(seconds):.2f}", ", ".join(runs[-1]["imported"]),
        ])  # fmt: skip
    machine.section(f"loading a policy in a fresh process, median of {args.repeats}")
    print(machine.table(["agent", "import + load", "(min-max)", "heavy packages imported"], rows))


if __name__ == "__main__":
    main()
