"""Run one bench script in two checkouts, alternating, so both see the same machine load.

Run from the repository root:
`MUJOCO_GL=egl python bench/side_by_side.py --base DIR [--rounds N] [--grep TEXT ...] --
bench/bench_batch.py --agents demo --batches 1,16`.

Each round runs the command (a bench script path relative to a checkout, then its
arguments) in `--base` (another checkout of dexdash: a `git worktree add` of the commit to
compare with) and in this one, each with its own code (`PYTHONPATH` and the working
directory set to the checkout), the order swapped from round to round. It prints every
run's output in full and then, for each `--grep` text, the lines that contain it, per
checkout and round, side by side: the bench script's own figures (its medians over its own
repeats) for the two commits measured under the same conditions.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from machine import cpu_model, load_average, ram_gib

HERE = Path(__file__).resolve().parents[1]


def _commit(checkout: Path) -> str:
    out = subprocess.run(
        ["git", "-C", str(checkout), "log", "-1", "--format=%h %s"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    return out.stdout.strip() or "(not a git checkout)"


def _run(checkout: Path, command: list[str]) -> tuple[str, float]:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    env.setdefault("MUJOCO_GL", "egl")
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, *command], cwd=checkout, env=env, capture_output=True, text=True,
        check=False,
    )  # fmt: skip
    elapsed = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(
            f"{command} failed in {checkout} (exit {done.returncode}):\n{done.stdout}\n"
            f"{done.stderr}"
        )
    return done.stdout, elapsed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, required=True, help="the checkout to compare with")
    parser.add_argument("--rounds", type=int, default=2, help="runs in each checkout")
    parser.add_argument("--grep", action="append", default=[], help="lines to tabulate")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- SCRIPT [ARGS...]")
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("give the bench command after --, e.g. -- bench/bench_batch.py")
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1; got {args.rounds}")
    checkouts = {"base": args.base.resolve(), "this": HERE}
    for name, checkout in checkouts.items():
        if not (checkout / command[0]).is_file():
            parser.error(f"{command[0]} is not in the {name} checkout {checkout}")
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores, {ram_gib()}; load {load_average()}")
    print("command:", " ".join(["python", *sys.argv]))
    for name, checkout in checkouts.items():
        print(f"{name}: {checkout} at {_commit(checkout)}")
    outputs: dict[str, list[str]] = {name: [] for name in checkouts}
    for r in range(args.rounds):
        order = list(checkouts) if r % 2 == 0 else list(reversed(checkouts))
        for name in order:
            out, elapsed = _run(checkouts[name], command)
            outputs[name].append(out)
            print(f"\n===== round {r + 1}, {name} ({elapsed:.0f} s) =====\n{out}", flush=True)
    for text in args.grep:
        print(f"\n----- lines with {text!r} -----")
        for name, runs in outputs.items():
            for r, out in enumerate(runs):
                for line in out.splitlines():
                    if text in line:
                        print(f"{name} r{r + 1}: {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
