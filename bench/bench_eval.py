"""Benchmark of `dexdash eval` (`dexdash.evaluate`): overhead and parallel speed-up.

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_eval.py [--episodes K] [--repeats N] [--quick]`.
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
  episodes run: `dexdash.rollout.pool.StepClock` puts one `perf_counter` pair around every
  `env.step` call (physics, IK, observation), and the runner puts one around every
  `policy(obs)` call; both sums come back with each episode (`EvalResult.timing`). What is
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
import resource
import statistics
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_env import command_line, machine_lines

import dexdash
from dexdash.errors import DexdashError

OVERHEAD_TARGET = 1.25
SPEEDUP_TARGET = 1.7


@dataclass(frozen=True)
class Pair:
    """One `workers=1` run and one `workers=2` run of the same episodes."""

    wall1_s: float
    inside1_s: float
    sim1_s: float
    wall2_s: float
    inside2_s: float
    cpu1_s: float
    cpu2_s: float
    load_1min: float
    success_rate: float

    @property
    def overhead(self) -> float:
        return self.wall1_s / self.inside1_s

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


def bench_agent(
    agent: str, *, task: str | None, episodes: int, repeats: int, videos: Sequence[bool]
) -> list[str]:
    lines = [f"agent {agent!r}, {episodes} episodes per run, {repeats} pairs after 1 warm-up"]
    lines.append(
        "| video | overhead ratio (w=1) | speed-up w=2 / w=1 | wall w=1 (s) | wall w=2 (s) "
        "| inside w=1 (s) | physics share of inside | inside w=2 / w=1 | cores busy w=1 "
        "| speed-up bound, 2 free cores | load avg (1 min) |"
    )
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(lines), flush=True)
    verdicts = []
    for video in videos:
        measure(agent, task=task, episodes=episodes, video=video, index=0)  # warm-up
        pairs = [
            measure(agent, task=task, episodes=episodes, video=video, index=k)
            for k in range(repeats)
        ]
        overhead = [p.overhead for p in pairs]
        speedup = [p.speedup for p in pairs]
        lines.append(
            f"| {'on' if video else 'off'} | {_median(overhead, '.3f')} "
            f"| {_median(speedup, '.2f')} | {_median([p.wall1_s for p in pairs], '.2f')} "
            f"| {_median([p.wall2_s for p in pairs], '.2f')} "
            f"| {_median([p.inside1_s for p in pairs], '.2f')} "
            f"| {statistics.median(p.sim1_s / p.inside1_s for p in pairs):.0%} "
            f"| {_median([p.contention for p in pairs], '.2f')} "
            f"| {_median([p.cores1 for p in pairs], '.2f')} "
            f"| {_median([p.bound for p in pairs], '.2f')} "
            f"| {_median([p.load_1min for p in pairs], '.2f')} |"
        )
        print(lines[-1], flush=True)
        med_speedup = statistics.median(speedup)
        if not video:
            med_overhead = statistics.median(overhead)
            met = "met" if med_overhead <= OVERHEAD_TARGET else "MISSED"
            verdicts.append(
                f"overhead ratio {med_overhead:.3f} (target <= {OVERHEAD_TARGET}): {met}"
            )
        met = "met" if med_speedup >= SPEEDUP_TARGET else "MISSED"
        verdicts.append(
            f"speed-up video {'on' if video else 'off'} {med_speedup:.2f}x "
            f"(target >= {SPEEDUP_TARGET}x): {met}"
        )
        verdicts[-1] += f"; success rate {pairs[0].success_rate:.0%}"
    return [*lines, *(f"  {agent}: {v}" for v in verdicts)]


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
        summary += bench_agent(
            agent, task=task, episodes=episodes, repeats=args.repeats, videos=videos
        )
    print("\nsummary")
    print("\n".join(line for line in summary if line.startswith("  ")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
