"""Benchmark of the MuJoCo bimanual environment: step rate, overhead, rendering, expert.

Run from the repository root: `python bench/bench_env.py [--quick] [--repeats N] [--seeds N]`.
It prints the machine, the exact command and four tables, for every task of
`dexdash.sim.task_names()` (or `--tasks`):

1. Step rate, the robot drawn with meshes (`robot_visual="meshes"`, the default) and with
   primitives, side by side. For each task and look, `--episodes` scripted-expert episodes
   (seeds `derive_seed(0, j)`, each until done or `env.task.default_horizon`) are played,
   so the contacts are those of a real grasp. Only the `env.step` calls are timed (one
   `perf_counter` pair around each call); the expert's own time is outside the timer.
   One warm-up repeat is discarded, then `--repeats` repeats, the two looks alternating
   which goes first; each gives steps / sum(step times). The episodes are deterministic
   (and the same physics in both looks), so every repeat does the same work and the
   spread between repeats is the machine's noise; the meshes should cost nothing here.

2. Overhead over bare physics (target: env.step at most 1.3x the bare physics). One expert
   episode per task is recorded: the full physics state before each step
   (`env.get_state()`: time, qpos, qvel, act, warm start, mocap, ctrl), the action, and the
   `data.ctrl` that `env.step` computed from it. Then, state by state, two candidates run
   side by side from that same state, each restored by `env.reset_to` (`mj_setState` +
   `mj_forward`) outside the timer:
     (a) `env.step(action)`: all the env does (action checks, two IK solves, hand
         conversion, the 25 substeps, divergence checks, kinematics for the observation,
         success, the observation dict);
     (b) `data.ctrl[:] = recorded ctrl; mj_step(m, d, nstep=25)`: the bare physics of the
         same control step.
   The order of (a) and (b) alternates from state to state, so cache and clock effects fall
   on both alike. Both must land on the recorded episode's `qpos` bit for bit (checked,
   column "qpos identical"), so they did the same physics. A repeat's ratio is
   sum(a) / sum(b) over all states; the table shows the median and each repeat.

3. Rendering. `env.render(height, width, camera_name="agentview")` at 256x256 and
   512x512 (update_scene + render + pixel read-back) on the CPU (MUJOCO_GL=egl, Mesa), of
   the same scene (an expert's state after a few steps) drawn three ways, side by side in
   the same repeats, their order rotating: the env with meshes (target: at most
   `FRAME_RATIO_TARGET` x the primitive frame at 256x256), the env with primitives, and a
   `mujoco.Renderer` of a copy of the primitive model with MuJoCo's default facets for
   round geoms (`visual.quality` numslices 28, numstacks 16; the env's model has 16 x 10:
   that ratio is what those facets cost). Each env keeps one renderer per size; its
   creation and first frame are the excluded warm-up. Each repeat renders `--frames`
   frames per size and look; a repeat's figure is its mean ms per frame, and the
   meshes / primitives ratio is the median of the repeats' ratios.

4. Expert success (target: at least 90%). `--seeds` episodes per task with seeds
   `derive_seed(0, i)`, horizon `env.task.default_horizon`; success means the env returned
   done=True (reward 1) within the horizon. Failures are listed with their seeds; a
   `SimulationError` counts as a failure and its message is printed.

Figures are medians over repeats with (min-max) beside them; the machine is shared, so
read the spread. The exit status is 0 once everything was measured, whether or not the
targets were met (the summary says which).
"""

from __future__ import annotations

import os

# Before mujoco is imported: it picks its GL backend at import time (CPU Mesa via EGL here).
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import copy
import cProfile
import hashlib
import io
import platform
import pstats
import shlex
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import machine
import mujoco
import numpy as np

import dexdash.sim
from dexdash.env import make_env
from dexdash.seeding import derive_seed
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.constants import SUBSTEPS
from dexdash.sim.tasks import make_expert, task_names

BASE_SEED = 0
RATIO_TARGET = 1.3  # env.step / bare physics, at most
FRAME_RATIO_TARGET = 2.0  # a 256x256 frame with meshes / with primitives, at most
SUCCESS_TARGET = 0.90  # expert success rate, at least
RENDER_SIZES_PX = (256, 512)
RENDER_CAMERA = "agentview"
# Expert steps played before the render benchmark, so the frames show the arms at work.
RENDER_SCENE_STEPS = 60
MUJOCO_DEFAULT_FACETS = (28, 16)  # visual.quality numslices, numstacks


# -- results ------------------------------------------------------------------------------


LOOKS = ("meshes", "primitive")  # robot_visual


@dataclass(frozen=True)
class StepRate:
    task: str
    steps_per_repeat: int
    steps_per_s: tuple[float, ...]  # one per repeat, the robot drawn with meshes
    primitive_steps_per_s: tuple[float, ...]  # the same repeats, drawn with primitives

    @property
    def mesh_ratio(self) -> float:
        """ms per step with meshes / with primitives: the ratio of the medians."""
        return statistics.median(self.primitive_steps_per_s) / statistics.median(self.steps_per_s)


@dataclass(frozen=True)
class Overhead:
    task: str
    n_states: int
    ratios: tuple[float, ...]  # sum(env.step) / sum(bare mj_step), one per repeat
    env_ms: tuple[float, ...]  # mean ms per env.step, one per repeat
    bare_ms: tuple[float, ...]  # mean ms per 25 bare mj_step, one per repeat
    qpos_mismatches: int  # replayed steps whose qpos differs from the recorded episode


@dataclass(frozen=True)
class RenderCost:
    task: str
    size_px: int
    ms_per_frame: tuple[float, ...]  # one per repeat, the robot drawn with meshes
    primitive_ms: tuple[float, ...]  # the same repeats, drawn with primitives
    default_facets_ms: tuple[float, ...]  # primitives with MuJoCo's default 28 x 16 facets

    @property
    def mesh_ratios(self) -> tuple[float, ...]:
        """Meshes / primitives, per repeat (rendered back to back: the load falls on both)."""
        return tuple(m / p for m, p in zip(self.ms_per_frame, self.primitive_ms, strict=True))

    @property
    def mesh_ratio(self) -> float:
        return statistics.median(self.mesh_ratios)


@dataclass(frozen=True)
class Failure:
    index: int
    seed: int
    steps: int
    reason: str


@dataclass(frozen=True)
class ExpertSuccess:
    task: str
    n_episodes: int
    success_steps: tuple[int, ...]  # control steps to success, of the successful episodes
    failures: tuple[Failure, ...]

    @property
    def rate(self) -> float:
        return len(self.success_steps) / self.n_episodes


@dataclass(frozen=True)
class Recorded:
    """One expert episode: per step, the state before it, its action, the ctrl and qpos after."""

    states: np.ndarray
    actions: np.ndarray
    ctrls: np.ndarray
    qpos_after: np.ndarray


# -- machine ------------------------------------------------------------------------------


def _sim_digest() -> str:
    """A short sha256 of dexdash/sim/*.py, naming the env code measured between commits."""
    sim_dir = Path(dexdash.sim.__file__).parent
    digest = hashlib.sha256()
    for path in sorted(sim_dir.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:12]


def machine_lines() -> list[str]:
    cores = os.cpu_count()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else cores
    load = machine.load_average()
    return [
        f"CPU        {machine.cpu_model()}, {cores} cores ({usable} usable), "
        f"RAM {machine.ram_gib()}",
        f"OS         {platform.platform()}",
        f"Python     {platform.python_version()}  mujoco {mujoco.__version__}  "
        f"numpy {np.__version__}  torch {machine.version('torch')}",
        f"MUJOCO_GL  {os.environ.get('MUJOCO_GL', '')}",
        f"commit     {machine.commit()}; sha256(dexdash/sim/*.py) {_sim_digest()}",
        f"load avg   {load} (1, 5, 15 min) at start",
    ]


def command_line() -> str:
    return f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')} " + shlex.join(["python", *sys.argv])


# -- 1. step rate -------------------------------------------------------------------------


def _timed_episode(env: BimanualEnv, seed: int) -> tuple[int, float]:
    """(steps, seconds inside env.step) of one expert episode, until done or the horizon."""
    env.seed(seed)
    obs = env.reset()
    expert = make_expert(env)
    expert.start_episode()
    in_step_s = 0.0
    steps = 0
    for _ in range(env.task.default_horizon):
        action = expert(obs)
        t0 = time.perf_counter()
        obs, _, done, _ = env.step(action)
        in_step_s += time.perf_counter() - t0
        steps += 1
        if done:
            break
    return steps, in_step_s


def bench_step_rate(task: str, *, repeats: int, episodes: int) -> StepRate:
    envs = {look: make_env(task, robot_visual=look) for look in LOOKS}
    seeds = [derive_seed(BASE_SEED, j) for j in range(episodes)]
    rates: dict[str, list[float]] = {look: [] for look in LOOKS}
    steps_per_repeat = 0
    for r in range(repeats + 1):  # repeat 0 is the warm-up
        for look in LOOKS if r % 2 == 0 else LOOKS[::-1]:
            steps, seconds = 0, 0.0
            for seed in seeds:
                n, s = _timed_episode(envs[look], seed)
                steps += n
                seconds += s
            if r > 0:
                rates[look].append(steps / seconds)
                steps_per_repeat = steps
    for env in envs.values():
        env.close()
    return StepRate(task, steps_per_repeat, tuple(rates["meshes"]), tuple(rates["primitive"]))


# -- 2. overhead over bare physics --------------------------------------------------------


def record_episode(env: BimanualEnv, seed: int) -> Recorded:
    env.seed(seed)
    obs = env.reset()
    expert = make_expert(env)
    expert.start_episode()
    states, actions, ctrls, qpos = [], [], [], []
    for _ in range(env.task.default_horizon):
        action = expert(obs)
        states.append(env.get_state()["states"])
        obs, _, done, _ = env.step(action)
        actions.append(action)
        ctrls.append(env.data.ctrl.copy())
        qpos.append(env.data.qpos.copy())
        if done:
            break
    return Recorded(np.array(states), np.array(actions), np.array(ctrls), np.array(qpos))


def _restore(env: BimanualEnv, state: np.ndarray) -> None:
    """The recorded state back in `env.data` (`mj_setState` + `mj_forward`), untimed."""
    env.reset_to({"states": state})


def bench_overhead(task: str, *, repeats: int) -> Overhead:
    env = make_env(task)
    rec = record_episode(env, derive_seed(BASE_SEED, 0))
    m, d = env.model, env.data
    ratios: list[float] = []
    env_ms: list[float] = []
    bare_ms: list[float] = []
    mismatches = 0
    for r in range(repeats + 1):  # repeat 0 is the warm-up
        env_s = bare_s = 0.0
        for k, state in enumerate(rec.states):
            for which in ("env", "bare") if k % 2 == 0 else ("bare", "env"):
                _restore(env, state)
                if which == "env":
                    t0 = time.perf_counter()
                    env.step(rec.actions[k])
                    env_s += time.perf_counter() - t0
                else:
                    d.ctrl[:] = rec.ctrls[k]
                    t0 = time.perf_counter()
                    mujoco.mj_step(m, d, nstep=SUBSTEPS)
                    bare_s += time.perf_counter() - t0
                if r == 0 and not np.array_equal(d.qpos, rec.qpos_after[k]):
                    mismatches += 1
        if r > 0:
            n = len(rec.states)
            ratios.append(env_s / bare_s)
            env_ms.append(1e3 * env_s / n)
            bare_ms.append(1e3 * bare_s / n)
    env.close()
    return Overhead(task, len(rec.states), tuple(ratios), tuple(env_ms), tuple(bare_ms), mismatches)


def profile_step(task: str, *, top: int = 18) -> str:
    """cProfile of env.step over one replayed expert episode, by own time."""
    env = make_env(task)
    rec = record_episode(env, derive_seed(BASE_SEED, 0))
    profiler = cProfile.Profile()
    for k, state in enumerate(rec.states):
        _restore(env, state)
        profiler.enable()
        env.step(rec.actions[k])
        profiler.disable()
    env.close()
    out = io.StringIO()
    pstats.Stats(profiler, stream=out).sort_stats("tottime").print_stats(top)
    return out.getvalue()


# -- 3. rendering -------------------------------------------------------------------------


def bench_render(task: str, *, repeats: int, frames: int) -> list[RenderCost]:
    env = make_env(task, seed=derive_seed(BASE_SEED, 0))
    obs = env.reset()
    expert = make_expert(env)
    expert.start_episode()
    for _ in range(RENDER_SCENE_STEPS):
        obs, *_ = env.step(expert(obs))
    primitive = make_env(task, robot_visual="primitive")
    primitive.reset_to({"states": env.get_state()["states"]})  # the same scene, its own model
    default_model = copy.copy(primitive.model)
    default_model.vis.quality.numslices = MUJOCO_DEFAULT_FACETS[0]
    default_model.vis.quality.numstacks = MUJOCO_DEFAULT_FACETS[1]
    default_renderers = {s: mujoco.Renderer(default_model, s, s) for s in RENDER_SIZES_PX}

    def render_default(size: int) -> None:
        renderer = default_renderers[size]
        renderer.update_scene(primitive.data, camera=RENDER_CAMERA)
        renderer.render()

    renders = {
        "meshes": lambda size: env.render(height=size, width=size, camera_name=RENDER_CAMERA),
        "primitive": lambda size: primitive.render(
            height=size, width=size, camera_name=RENDER_CAMERA
        ),
        "default": render_default,
    }
    for size in RENDER_SIZES_PX:  # warm-up: renderer creation and the first frame
        for render in renders.values():
            render(size)
    figures = {(size, kind): [] for size in RENDER_SIZES_PX for kind in renders}
    kinds = list(renders)
    for k in range(repeats):
        for size in RENDER_SIZES_PX:
            for kind in kinds[k % 3 :] + kinds[: k % 3]:
                t0 = time.perf_counter()
                for _ in range(frames):
                    renders[kind](size)
                figures[size, kind].append(1e3 * (time.perf_counter() - t0) / frames)
    for renderer in default_renderers.values():
        renderer.close()
    env.close()
    primitive.close()
    return [
        RenderCost(
            task,
            size,
            tuple(figures[size, "meshes"]),
            tuple(figures[size, "primitive"]),
            tuple(figures[size, "default"]),
        )
        for size in RENDER_SIZES_PX
    ]


# -- 4. expert success --------------------------------------------------------------------


def bench_expert(task: str, *, n_seeds: int) -> ExpertSuccess:
    env = make_env(task)
    horizon = env.task.default_horizon
    success_steps: list[int] = []
    failures: list[Failure] = []
    for i in range(n_seeds):
        seed = derive_seed(BASE_SEED, i)
        env.seed(seed)
        obs = env.reset()
        expert = make_expert(env)
        expert.start_episode()
        steps = 0
        reason = f"no success within the horizon of {horizon} steps"
        try:
            for _ in range(horizon):
                obs, reward, done, _ = env.step(expert(obs))
                steps += 1
                if done or reward >= 1.0:
                    reason = ""
                    break
        except env.rollout_exceptions as exc:
            reason = f"{type(exc).__name__}: {exc}"
        if reason:
            failures.append(Failure(i, seed, steps, reason))
        else:
            success_steps.append(steps)
    env.close()
    return ExpertSuccess(task, n_seeds, tuple(success_steps), tuple(failures))


# -- report -------------------------------------------------------------------------------


def _median_spread(xs: Sequence[float], fmt: str) -> str:
    return f"{statistics.median(xs):{fmt}} ({min(xs):{fmt}}-{max(xs):{fmt}})"


def _each(xs: Sequence[float], fmt: str) -> str:
    return " ".join(f"{x:{fmt}}" for x in xs)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Benchmark the dexdash MuJoCo environment (see the module docstring)."
    )
    parser.add_argument(
        "--quick", action="store_true", help="smoke run: 2 repeats, 5 seeds, 1 episode, 2 frames"
    )
    parser.add_argument(
        "--repeats", type=int, default=None, help="timed repeats after one warm-up (default 5)"
    )
    parser.add_argument(
        "--seeds", type=int, default=None, help="expert episodes per task (default 50)"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="expert episodes per repeat of the step-rate benchmark (default 3)",
    )
    parser.add_argument(
        "--frames", type=int, default=None, help="frames per size and repeat (default 4)"
    )
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=list(task_names()),
        choices=task_names(),
        help="tasks to measure",
    )
    parser.add_argument(
        "--profile", action="store_true", help="also print a cProfile of env.step per task"
    )
    args = parser.parse_args(argv)
    defaults = {"repeats": 5, "seeds": 50, "episodes": 3, "frames": 4}
    quick = {"repeats": 2, "seeds": 5, "episodes": 1, "frames": 2}
    for name, default in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, quick[name] if args.quick else default)
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    t_start = time.perf_counter()
    print("dexdash environment benchmark")
    print("command    " + command_line())
    for line in machine_lines():
        print(line)
    print(
        f"settings   repeats {args.repeats} (+1 warm-up), {args.episodes} episode(s) per "
        f"step-rate repeat, {args.frames} frame(s) per render repeat, {args.seeds} expert seeds"
    )

    machine.section(
        "1. env.step rate, no rendering, meshes vs primitives side by side "
        "(expert-driven episodes; only env.step timed)"
    )
    rates = [bench_step_rate(t, repeats=args.repeats, episodes=args.episodes) for t in args.tasks]
    print(
        machine.table(
            [
                "task",
                "steps/repeat",
                "meshes steps/s median (min-max)",
                "ms/step",
                "primitives steps/s median (min-max)",
                "ms/step",
                "meshes / primitives (ms)",
            ],
            [
                [
                    r.task,
                    str(r.steps_per_repeat),
                    _median_spread(r.steps_per_s, ".0f"),
                    f"{1e3 / statistics.median(r.steps_per_s):.2f}",
                    _median_spread(r.primitive_steps_per_s, ".0f"),
                    f"{1e3 / statistics.median(r.primitive_steps_per_s):.2f}",
                    f"{r.mesh_ratio:.3f}",
                ]
                for r in rates
            ],
        )
    )

    machine.section(
        f"2. env.step / {SUBSTEPS} bare mj_step from the same states (target <= {RATIO_TARGET}x)"
    )
    overheads = [bench_overhead(t, repeats=args.repeats) for t in args.tasks]
    print(
        machine.table(
            [
                "task",
                "states",
                "ratio median (min-max)",
                "env ms",
                "bare ms",
                "repeats (ratio)",
                "qpos identical",
            ],
            [
                [
                    o.task,
                    str(o.n_states),
                    _median_spread(o.ratios, ".3f"),
                    f"{statistics.median(o.env_ms):.3f}",
                    f"{statistics.median(o.bare_ms):.3f}",
                    _each(o.ratios, ".3f"),
                    "yes" if o.qpos_mismatches == 0 else f"NO ({o.qpos_mismatches} differ)",
                ]
                for o in overheads
            ],
        )
    )

    machine.section(
        f"3. CPU render, camera {RENDER_CAMERA}, meshes vs primitives side by side "
        f"(warm-up excluded; target at 256x256: meshes <= {FRAME_RATIO_TARGET}x primitives)"
    )
    renders = [
        c for t in args.tasks for c in bench_render(t, repeats=args.repeats, frames=args.frames)
    ]
    print(
        machine.table(
            [
                "task",
                "size",
                "meshes ms/frame median (min-max)",
                "primitives ms/frame median (min-max)",
                "meshes / primitives median (min-max)",
                "repeats (meshes ms/frame)",
                "primitives, 28x16 facets",
                "28x16 / primitives",
            ],
            [
                [
                    c.task,
                    f"{c.size_px}x{c.size_px}",
                    _median_spread(c.ms_per_frame, ".1f"),
                    _median_spread(c.primitive_ms, ".1f"),
                    _median_spread(c.mesh_ratios, ".2f"),
                    _each(c.ms_per_frame, ".1f"),
                    _median_spread(c.default_facets_ms, ".1f"),
                    f"{sum(c.default_facets_ms) / sum(c.primitive_ms):.2f}",
                ]
                for c in renders
            ],
        )
    )

    machine.section(
        f"4. scripted expert success, seeds derive_seed({BASE_SEED}, i), i < {args.seeds} "
        f"(target >= {SUCCESS_TARGET:.0%})"
    )
    experts = [bench_expert(t, n_seeds=args.seeds) for t in args.tasks]
    print(
        machine.table(
            ["task", "success", "rate", "steps to success median (min-max)", "failed seeds"],
            [
                [
                    e.task,
                    f"{len(e.success_steps)}/{e.n_episodes}",
                    f"{e.rate:.0%}",
                    _median_spread(e.success_steps, ".0f") if e.success_steps else "-",
                    ", ".join(str(f.seed) for f in e.failures) or "-",
                ]
                for e in experts
            ],
        )
    )
    for e in experts:
        for f in e.failures:
            print(f"  {e.task} i={f.index} seed={f.seed} after {f.steps} steps: {f.reason}")

    if args.profile:
        for task in args.tasks:
            machine.section(f"profile of env.step, {task} (one replayed expert episode)")
            print(profile_step(task))

    machine.section("summary against the targets")
    for o in overheads:
        ratio = statistics.median(o.ratios)
        verdict = "met" if ratio <= RATIO_TARGET else "MISSED"
        print(f"{o.task:<12} env.step / bare physics {ratio:.3f}x <= {RATIO_TARGET}x: {verdict}")
    for c in renders:
        if c.size_px == 256:
            verdict = "met" if c.mesh_ratio <= FRAME_RATIO_TARGET else "MISSED"
            print(
                f"{c.task:<12} 256x256 frame, meshes / primitives {c.mesh_ratio:.2f}x "
                f"<= {FRAME_RATIO_TARGET}x: {verdict}"
            )
    for e in experts:
        verdict = "met" if e.rate >= SUCCESS_TARGET else "MISSED"
        print(f"{e.task:<12} expert success {e.rate:.0%} >= {SUCCESS_TARGET:.0%}: {verdict}")
    print(f"\ntotal wall time {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
