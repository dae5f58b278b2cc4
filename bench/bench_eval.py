"""Benchmark of `dexdash eval` (`dexdash.evaluate`): overhead and parallel speed-up.

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_eval.py [--episodes K] [--repeats N] [--mode M] [--quick]`.
It prints the machine, the exact command and one table per agent: the scripted `expert`
and, when it is installed, the bundled `demo` diffusion policy (`load_agent("demo")`).

For each agent, K episodes (`--episodes`, default 100, of the expert on `--task`;
`--demo_episodes`, default 40, of the demo in its checkpoint's env; seeds
`derive_seed(0, i)`, the checkpoint's or the task's horizon, ending on success) are
evaluated with `workers=1` and with `workers=2`, once without video and once with
robomimic's default video (`--video_path`, agentview 512x512, every 5
steps, 20 fps). One warm-up pair is discarded, then `--repeats` pairs run, the order of
the two worker counts alternating from pair to pair. Figures are medians (min-max).

- Overhead ratio (target <= 1.25, no video, `workers=1`): the wall time of the whole
  `evaluate()` call (agent loading, env building, every episode, output writing) divided
  by the time spent inside physics and policy. The inside time is measured where the
  episodes run: the episode loop (`dexdash.rollout.episode`) puts one `perf_counter`
  pair around every `env.step` call (physics, IK, observation) and one around every
  policy call; both sums come back with each episode (`EvalResult.timing`). What is
  outside: resets, `get_state` per step, success checks, trajectory building, the
  progress bar and, with video, rendering and encoding.
- Speed-up (target >= 1.7x on 2 cores): wall time with `workers=1` over wall time with
  `workers=2` (this process and one spawned worker; the worker's start-up, loading its env
  and policy once, is inside the `workers=2` wall time). The same with video on.
- Cores busy with `workers=1`: CPU seconds of this process and its children (the workers,
  the ffmpeg encoder) over the wall time. With video, one worker already keeps more than
  one core busy (Mesa's llvmpipe renders with a thread per core; ffmpeg encodes in its own
  process). The speed-up bound is what two free cores would allow: the `workers=1` wall
  time over half the CPU seconds of the `workers=2` run.

`--mode cli` (and `both`, the default) measures the same pairs through the command line
as a user runs it: `python -m dexdash eval --agent A --n_rollouts K --seed 0 --workers W
[--video_path F]` as a subprocess, its wall time taken from outside, so the interpreter's
start-up and imports (torch for the demo) are in both runs of a pair. Its table adds that
start-up: the wall time of a one-step run (`--n_rollouts 1 --horizon 1`), the part of a run
that two workers cannot share, so it bounds their speed-up at small K. The overhead ratio
is measured in this process only (`--mode api`): the inside time is not visible from
outside a subprocess.

The machine may be shared: the load average before each pair is printed, and so is the
time inside physics and policy with 2 workers over that with 1 (the same episodes, so 1.0
when each worker had a core of its own, up to 2.0 when they shared one): two workers can
only be twice as fast when two cores are free. The exit status is 0 once
everything was measured, whether or not the targets were met (the summary says which).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_env import command_line, machine_lines

import dexdash
from dexdash.errors import DexdashError

OVERHEAD_TARGET = 1.25
SPEEDUP_TARGET = 1.7


@dataclass(frozen=True)
class WallPair:
    """One `workers=1` run and one `workers=2` run of the same episodes: wall and CPU."""

    wall1_s: float
    wall2_s: float
    cpu1_s: float
    cpu2_s: float
    load_1min: float
    success_rate: float

    @property
    def speedup(self) -> float:
        return self.wall1_s / self.wall2_s

    @property
    def cores1(self) -> float:
        """Cores kept busy by the `workers=1` run (CPU seconds of every process / wall)."""
        return self.cpu1_s / self.wall1_s

    @property
    def bound(self) -> float:
        """The speed-up two free cores would allow: w=1 wall over w=2 CPU seconds / 2."""
        return self.wall1_s / (self.cpu2_s / 2)


@dataclass(frozen=True)
class Pair(WallPair):
    """A pair run in this process: also the time inside physics and policy."""

    inside1_s: float
    sim1_s: float
    inside2_s: float

    @property
    def overhead(self) -> float:
        return self.wall1_s / self.inside1_s

    @property
    def contention(self) -> float:
        """Physics + policy seconds with 2 workers over those with 1: the same work, so
        1.0 when each worker had a core to itself, 2.0 when both shared one."""
        return self.inside2_s / self.inside1_s


def _median(values: Sequence[float], fmt: str) -> str:
    return f"{format(statistics.median(values), fmt)} ({format(min(values), fmt)}-" + (
        f"{format(max(values), fmt)})"
    )


def _cpu_s() -> float:
    """CPU seconds of this process and of its waited-for children (workers, ffmpeg)."""
    own, children = (
        resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
    )
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _run(agent: str, *, task: str | None, episodes: int, workers: int, video_dir: Path | None):
    video = None if video_dir is None else video_dir / f"{agent}_w{workers}.mp4"
    cpu0 = _cpu_s()
    result = dexdash.evaluate(
        agent,
        env=task,
        n_rollouts=episodes,
        seed=0,
        workers=workers,
        video_path=video,
        progress=False,
    )
    return result, _cpu_s() - cpu0


def measure(agent: str, *, task: str | None, episodes: int, video: bool, index: int) -> Pair:
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_eval_") as tmp:
        video_dir = Path(tmp) if video else None
        order = (1, 2) if index % 2 == 0 else (2, 1)
        results = {
            w: _run(agent, task=task, episodes=episodes, workers=w, video_dir=video_dir)
            for w in order
        }
    (one, cpu1), (two, cpu2) = results[1], results[2]
    assert [e.seed for e in one.episodes] == [e.seed for e in two.episodes]
    assert [e.horizon for e in one.episodes] == [e.horizon for e in two.episodes]
    return Pair(
        wall1_s=one.timing.wall_s,
        inside1_s=one.timing.inside_s,
        sim1_s=one.timing.sim_s,
        wall2_s=two.timing.wall_s,
        inside2_s=two.timing.inside_s,
        cpu1_s=cpu1,
        cpu2_s=cpu2,
        load_1min=load,
        success_rate=one.stats["Success_Rate"],
    )


def _children_cpu_s() -> float:
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return children.ru_utime + children.ru_stime


def _run_cli(agent: str, task: str | None, *args: str) -> tuple[float, float, dict]:
    """Wall and CPU seconds of one `python -m dexdash eval` (its workers and ffmpeg
    included: each process waits for its children) and its --json_path stats."""
    with tempfile.TemporaryDirectory(prefix="bench_eval_cli_") as tmp:
        stats_path = Path(tmp) / "stats.json"
        command = [sys.executable, "-m", "dexdash", "eval", "--agent", agent, "--seed", "0"]
        command += ["--json_path", str(stats_path), *(("--env", task) if task else ()), *args]
        command = [a.replace("{tmp}", tmp) for a in command]
        cpu0, t0 = _children_cpu_s(), time.perf_counter()
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        wall = time.perf_counter() - t0
        return wall, _children_cpu_s() - cpu0, json.loads(stats_path.read_text())


def measure_cli(agent: str, *, task: str | None, episodes: int, video: bool, index: int):
    load = os.getloadavg()[0]
    video_args = ("--video_path", "{tmp}/video.mp4") if video else ()
    runs = {}
    for w in (1, 2) if index % 2 == 0 else (2, 1):
        runs[w] = _run_cli(
            agent, task, "--n_rollouts", str(episodes), "--workers", str(w), *video_args
        )
    (wall1, cpu1, stats1), (wall2, cpu2, stats2) = runs[1], runs[2]
    assert [e["seed"] for e in stats1["episodes"]] == [e["seed"] for e in stats2["episodes"]]
    assert [e["steps"] for e in stats1["episodes"]] == [e["steps"] for e in stats2["episodes"]]
    return WallPair(wall1, wall2, cpu1, cpu2, load, stats1["Success_Rate"])


def _measured_pairs(measure_one: Any, agent: str, *, video: bool, repeats: int, **kw: Any):
    """One discarded warm-up pair, then `repeats` pairs (worker counts in alternating order)."""
    measure_one(agent, video=video, index=0, **kw)
    return [measure_one(agent, video=video, index=k, **kw) for k in range(repeats)]


def _speedup_verdict(label: str, video: bool, pairs: Sequence[WallPair]) -> str:
    med = statistics.median(p.speedup for p in pairs)
    met = "met" if med >= SPEEDUP_TARGET else "MISSED"
    return (
        f"{label}speed-up video {'on' if video else 'off'} {med:.2f}x "
        f"(target >= {SPEEDUP_TARGET}x): {met}; success rate {pairs[0].success_rate:.0%}"
    )


def _bench(
    title: str,
    columns: Sequence[str],
    measure_one: Any,
    row: Any,
    verdicts_of: Any,
    *,
    agent: str,
    task: str | None,
    episodes: int,
    repeats: int,
    videos: Sequence[bool],
) -> list[str]:
    """Measure pairs for each video setting; one table row (`row(video, pairs)`, cells)
    per setting, then the verdicts (`verdicts_of(video, pairs)`)."""
    lines = [title, "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    print("\n".join(lines), flush=True)
    verdicts = []
    for video in videos:
        pairs = _measured_pairs(
            measure_one, agent, task=task, episodes=episodes, video=video, repeats=repeats
        )
        lines.append("| " + " | ".join(row(video, pairs)) + " |")
        print(lines[-1], flush=True)
        verdicts += verdicts_of(video, pairs)
    return [*lines, *(f"  {agent}: {v}" for v in verdicts)]


# The columns both tables end with (`_common_cells` "cores1", "bound", "load").
_LAST_COLUMNS = ("cores busy w=1", "speed-up bound, 2 free cores", "load avg (1 min)")


def _common_cells(pairs: Sequence[WallPair]) -> dict[str, str]:
    return {
        "speed-up": _median([p.speedup for p in pairs], ".2f"),
        "wall1": _median([p.wall1_s for p in pairs], ".2f"),
        "wall2": _median([p.wall2_s for p in pairs], ".2f"),
        "cores1": _median([p.cores1 for p in pairs], ".2f"),
        "bound": _median([p.bound for p in pairs], ".2f"),
        "load": _median([p.load_1min for p in pairs], ".2f"),
    }


def bench_cli(agent: str, *, task: str | None, episodes: int, **kw: Any) -> list[str]:
    startup = [_run_cli(agent, task, "--n_rollouts", "1", "--horizon", "1")[0] for _ in range(3)]
    title = (
        f"agent {agent!r} through `python -m dexdash eval`, {episodes} episodes per run, "
        f"{kw['repeats']} pairs after 1 warm-up; start-up (a one-step run, 3 runs): "
        f"{_median(startup, '.2f')} s"
    )
    columns = (
        "video",
        "speed-up w=2 / w=1",
        "wall w=1 (s)",
        "wall w=2 (s)",
        *_LAST_COLUMNS,
    )

    def row(video: bool, pairs: Sequence[WallPair]) -> list[str]:
        c = _common_cells(pairs)
        keys = ("speed-up", "wall1", "wall2", "cores1", "bound", "load")
        return ["on" if video else "off", *(c[k] for k in keys)]

    def verdicts_of(video: bool, pairs: Sequence[WallPair]) -> list[str]:
        return [_speedup_verdict("CLI ", video, pairs)]

    return _bench(
        title,
        columns,
        measure_cli,
        row,
        verdicts_of,
        agent=agent,
        task=task,
        episodes=episodes,
        **kw,
    )


def bench_agent(agent: str, *, task: str | None, episodes: int, **kw: Any) -> list[str]:
    title = f"agent {agent!r}, {episodes} episodes per run, {kw['repeats']} pairs after 1 warm-up"
    columns = (
        "video",
        "overhead ratio (w=1)",
        "speed-up w=2 / w=1",
        "wall w=1 (s)",
        "wall w=2 (s)",
        "inside w=1 (s)",
        "physics share of inside",
        "inside w=2 / w=1",
        *_LAST_COLUMNS,
    )

    def row(video: bool, pairs: Sequence[Pair]) -> list[str]:
        c = _common_cells(pairs)
        return [
            "on" if video else "off",
            _median([p.overhead for p in pairs], ".3f"),
            c["speed-up"],
            c["wall1"],
            c["wall2"],
            _median([p.inside1_s for p in pairs], ".2f"),
            f"{statistics.median(p.sim1_s / p.inside1_s for p in pairs):.0%}",
            _median([p.contention for p in pairs], ".2f"),
            c["cores1"],
            c["bound"],
            c["load"],
        ]

    def verdicts_of(video: bool, pairs: Sequence[Pair]) -> list[str]:
        verdicts = []
        if not video:
            med_overhead = statistics.median(p.overhead for p in pairs)
            met = "met" if med_overhead <= OVERHEAD_TARGET else "MISSED"
            verdicts.append(
                f"overhead ratio {med_overhead:.3f} (target <= {OVERHEAD_TARGET}): {met}"
            )
        return [*verdicts, _speedup_verdict("", video, pairs)]

    return _bench(
        title,
        columns,
        measure,
        row,
        verdicts_of,
        agent=agent,
        task=task,
        episodes=episodes,
        **kw,
    )


def _demo_available() -> bool:
    from dexdash.policy import load_agent

    try:
        load_agent("demo", progress=False)
    except DexdashError as exc:
        print(f"(no 'demo' agent: {exc})")
        return False
    return True


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="expert episodes per run (K)")
    parser.add_argument(
        "--demo_episodes", type=int, default=40, help="demo episodes per run (K for the demo)"
    )
    parser.add_argument("--repeats", type=int, default=5, help="measured pairs per setting")
    parser.add_argument("--task", default="lift_box", help="task of the expert")
    parser.add_argument(
        "--agents", nargs="+", default=["expert", "demo"], help="agents (demo: if installed)"
    )
    parser.add_argument(
        "--video", choices=("off", "on", "both"), default="both", help="settings to measure"
    )
    parser.add_argument(
        "--mode",
        choices=("api", "cli", "both"),
        default="both",
        help="api: dexdash.evaluate in this process; cli: python -m dexdash eval subprocesses",
    )
    parser.add_argument("--quick", action="store_true", help="6 episodes, 1 pair: a smoke run")
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes, args.demo_episodes, args.repeats = 6, 6, 1

    print("\n".join(machine_lines()))
    print(f"command    {command_line()}")
    summary = []
    for agent in args.agents:
        if agent == "demo" and not _demo_available():
            continue
        task = args.task if agent == "expert" else None
        print()
        videos = {"off": (False,), "on": (True,), "both": (False, True)}[args.video]
        episodes = args.demo_episodes if agent == "demo" else args.episodes
        kwargs = {"task": task, "episodes": episodes, "repeats": args.repeats, "videos": videos}
        if args.mode in ("api", "both"):
            summary += bench_agent(agent, **kwargs)
        if args.mode in ("cli", "both"):
            print()
            summary += bench_cli(agent, **kwargs)
    print("\nsummary")
    print("\n".join(line for line in summary if line.startswith("  ")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
