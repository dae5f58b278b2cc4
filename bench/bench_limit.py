"""An evaluation against the physics limit: its wall time over the bare physics of the same
recorded episodes, side by side in one run, and where the rest of its time goes.

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_limit.py [--configs demo:1,demo:16,robomimic:16]
[--episodes N] [--repeats R] [--robomimic_horizon T] [--device D]`
(`--episodes 4 --repeats 1 --configs demo:1,demo:16 --horizon 40` is a smoke run of under
a minute).

Each configuration `AGENT:B` runs, `--repeats` times, one `dexdash eval` process (`python
-m dexdash eval`'s own `main`, with timers around a few functions: see `--child`) of N
episodes (lift_box, seed 0, `--batch_size B --workers 1`, `--device D` when given, the
rollouts written to an HDF5 file), then, right after it in this process, the bare physics
of the same episodes: each recorded state set (`mj_setState`) and stepped the env's
substeps (`mj_step`), on one thread. The ratio is the evaluation's wall time (process
start to exit) over that physics time. Agents: `demo` (the bundled diffusion policy; its
episodes end on success) and `robomimic` (a randomly initialised diffusion policy of
robomimic's default size, DDIM 10, built as `bench/bench_batch.py` builds it; its episodes
run `--robomimic_horizon` steps).

A configuration `AGENT@server:B` (the demo only) runs the same episodes as one job of a
server with one local worker, started in this process before the job is submitted: its
wall time is the job's, from `POST /api/jobs` to its completion (the worker loads the
agent and builds its envs in that time), against the bare physics of the job's episode
files; it has no breakdown.

The breakdown of the evaluation, in seconds: start-up (process start to the first control
step: interpreter, imports, agent, envs), policy (its calls in the loop: forwards and action
queues, summed over the threads that call it), of which beside env steps (the part of the
policy's calls that ran while some row stepped: two lanes, `dexdash.rollout.lanes`), env
steps (the wall time while any row's `env.step` ran, over all sim threads), of which physics
(`mj_step`, summed over the threads) and env Python (IK, clipping, observations:
`env.step` less `mj_step`, summed), recording (each step's record, each episode's
trajectory and its HDF5 write), rest of the loop (the wall time from the first policy call
to the last step's end while neither the policy, an env step nor recording ran: resets,
success checks, hooks), end (the last step to the process's exit: the stats,
closing files). Medians over the repeats.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import machine

_T0_ENV = "DEXDASH_BENCH_LIMIT_T0"
NAN = float("nan")
SERVED = "@server"  # a config AGENT@server:B runs as a server job


# -- the evaluation process (--child) ------------------------------------------------------


class _Timers:
    """Seconds spent in the wrapped functions, and the intervals of `env.step` calls (the
    threads that step a batch's rows add to them at once)."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}
        self.first: dict[str, float] = {}  # the first call's start
        self.steps: list[tuple[float, float]] = []
        # The intervals of the policy's calls (any thread) and of recording.
        self.intervals: dict[str, list[tuple[float, float]]] = {"policy": [], "recording": []}
        self.lock = threading.Lock()

    def add(self, name: str, seconds: float) -> None:
        with self.lock:
            self.totals[name] = self.totals.get(name, 0.0) + seconds

    def wrap(self, owner: Any, attr: str, name: str) -> None:
        inner = getattr(owner, attr)
        timers = self

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            timers.first.setdefault(name, t)
            try:
                return inner(*args, **kwargs)
            finally:
                end = time.perf_counter()
                timers.add(name, end - t)
                if name in timers.intervals:
                    with timers.lock:
                        timers.intervals[name].append((t, end))

        setattr(owner, attr, timed)

    def wrap_step(self, owner: Any) -> None:
        """`env.step`, keeping its interval (for the union over threads)."""
        inner = owner.step
        timers = self

        def step(env: Any, action: Any) -> Any:
            t = time.perf_counter()
            try:
                return inner(env, action)
            finally:
                end = time.perf_counter()
                with timers.lock:
                    timers.steps.append((t, end))

        owner.step = step


def _union_s(intervals: list[tuple[float, float]]) -> float:
    total, end = 0.0, float("-inf")
    for a, b in sorted(intervals):
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def child(out: Path, eval_args: list[str]) -> int:
    """Run `dexdash eval eval_args` with the timers, then write them to `out` (JSON)."""
    import mujoco

    import dexdash.io.hdf5 as hdf5
    import dexdash.rollout.results as results
    from dexdash.cli import main
    from dexdash.sim.bimanual_env import BimanualEnv

    timers = _Timers()
    timers.wrap(mujoco, "mj_step", "physics")
    try:
        import dexdash.rollout.control_step as asking

        timers.wrap(asking, "ask_policy", "policy")
    except ImportError:  # a checkout before the control step had its own module
        import dexdash.rollout.episode as asking

        timers.wrap(asking, "_ask", "policy")
    timers.wrap(results.EpisodeRecorder, "record", "recording")
    timers.wrap(results.EpisodeRecorder, "finish", "recording")
    timers.wrap(hdf5.DatasetWriter, "write_episode", "recording")
    timers.wrap_step(BimanualEnv)
    code = main(["eval", *eval_args])
    t_exit = time.perf_counter()
    first = min([a for a, _ in timers.steps] + [timers.first.get("policy", float("inf"))])
    last = max(b for _, b in timers.steps)
    t0 = float(os.environ[_T0_ENV])  # the parent's clock (time.time) at the spawn
    report = {
        "startup_s": time.time() - (time.perf_counter() - first) - t0,
        "loop_s": last - first,
        "end_s": t_exit - last,
        "steps_wall_s": _union_s(timers.steps),
        "busy_wall_s": _union_s(timers.steps + timers.intervals["policy"]),
        "accounted_wall_s": _union_s([*timers.steps, *itertools.chain(*timers.intervals.values())]),
        "env_step_s": sum(b - a for a, b in timers.steps),
        **{f"{k}_s": v for k, v in timers.totals.items()},
    }
    out.write_text(json.dumps(report))
    return int(code or 0)


# -- the bare physics of recorded episodes --------------------------------------------------


def bare_physics_s(dataset: Path) -> tuple[float, int]:
    """Seconds to set each recorded state and step it the env's substeps, one thread; and
    the number of control steps."""
    import h5py
    import mujoco
    import numpy as np

    from dexdash.env import make_env_from_args
    from dexdash.sim.bimanual_env import STATE_SPEC
    from dexdash.sim.constants import SUBSTEPS

    with h5py.File(dataset, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        states = [np.asarray(f["data"][name]["states"]) for name in f["data"]]
    env = make_env_from_args(env_args)
    m, d = env.model, env.data
    set_state, step = mujoco.mj_setState, mujoco.mj_step
    total, n = 0.0, 0
    for episode in states:
        t = time.perf_counter()
        for state in episode:
            set_state(m, d, state, STATE_SPEC)
            step(m, d, nstep=SUBSTEPS)
        total += time.perf_counter() - t
        n += len(episode)
    env.close()
    return total, n


# -- the parent -----------------------------------------------------------------------------


def _agent(name: str, directory: Path) -> tuple[str, list[str]]:
    """The `--agent` to evaluate and the extra eval flags."""
    if name == "demo":
        return "demo", []
    if name == "robomimic":
        from bench_policy import ROBOMIMIC_UNET, random_model, write_variant

        model = random_model("robomimic-default", ROBOMIMIC_UNET, "random init")
        path = write_variant(model, "ddim", 10, directory)
        return str(path), ["--horizon", str(ARGS.robomimic_horizon)]
    raise SystemExit(f"unknown agent {name!r}: demo or robomimic")


def _evaluate(agent: str, extra: list[str], batch: int, tmp: Path) -> dict[str, float]:
    dataset, timings = tmp / "rollouts.hdf5", tmp / "timings.json"
    for path in (dataset, timings):
        path.unlink(missing_ok=True)
    eval_args = [
        "--agent", agent, "--n_rollouts", str(ARGS.episodes), "--seed", "0",
        "--env", "lift_box", "--batch_size", str(batch), "--workers", "1",
        "--dataset_path", str(dataset), "--no_progress", *extra,
        *(["--horizon", str(ARGS.horizon)] if ARGS.horizon else []),
        *(["--device", ARGS.device] if ARGS.device else []),
    ]  # fmt: skip
    command = [sys.executable, __file__, "--child", str(timings), "--", *eval_args]
    env = dict(os.environ, **{_T0_ENV: repr(time.time())})
    t0 = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    report = json.loads(timings.read_text())
    physics, steps = bare_physics_s(dataset)
    return {"wall_s": wall, "bare_physics_s": physics, "control_steps": steps, **report}


def _serve(agent: str, extra: list[str], batch: int, tmp: Path) -> dict[str, float]:
    """The same episodes as a job of a server with one local worker (in this process; its
    worker already started): the job's wall time (submission to its last episode) against
    the bare physics of its episodes' files."""
    import httpx

    from dexdash.api import Settings
    from dexdash.jobs.store import Store

    # The test helpers' server; appended, so that the checkout's own dexdash is the one run.
    sys.path.append(str(Path(__file__).resolve().parents[1]))
    from tests.helpers.server import start_server

    if extra:
        raise SystemExit("a server config runs the demo only (AGENT@server:B with AGENT demo)")
    if ARGS.device:
        raise SystemExit("a server config runs the policy on the server's device: no --device")
    runs = Path(tempfile.mkdtemp(dir=tmp, prefix="runs-"))
    settings = Settings(runs_dir=runs, workers=1, shutdown_grace_s=0.0, viser_port=0)
    server = start_server(settings)
    body = {"agent": agent, "env": "lift_box", "n_rollouts": ARGS.episodes, "seed": 0,
            "batch_size": batch, **({"horizon": ARGS.horizon} if ARGS.horizon else {})}  # fmt: skip
    try:
        with httpx.Client(base_url=server.url, timeout=120) as client:
            t0 = time.perf_counter()
            response = client.post("/api/jobs", json=body)
            if response.status_code >= 300:
                raise SystemExit(f"POST /api/jobs {body}: {response.status_code} {response.text}")
            job_id = response.json()["id"]
            while (job := client.get(f"/api/jobs/{job_id}").json())["status"] not in (
                "completed", "failed", "cancelled",
            ):  # fmt: skip
                time.sleep(0.02)  # 20 ms polls: well under 1% of the job
            wall = time.perf_counter() - t0
    finally:
        server.stop()
    if job["status"] != "completed":
        raise SystemExit(f"job {job_id} {job['status']}: {job.get('error')}")
    store = Store(settings.store_path)
    files = [runs / job_id / row.artifacts["hdf5"] for row in store.episodes(job_id)]
    store.close()
    physics, steps = 0.0, 0
    for path in files:
        seconds, n = bare_physics_s(path)
        physics, steps = physics + seconds, steps + n
    return {"wall_s": wall, "bare_physics_s": physics, "control_steps": steps}


ROWS: tuple[tuple[str, str, Callable[[dict[str, float]], float]], ...] = (
    ("eval wall", "s", lambda r: r["wall_s"]),
    ("bare physics, 1 thread", "s", lambda r: r["bare_physics_s"]),
    ("ratio eval / physics", "x", lambda r: r["wall_s"] / r["bare_physics_s"]),
    ("start-up", "s", lambda r: r.get("startup_s", NAN)),
    ("policy", "s", lambda r: r.get("policy_s", NAN)),
    (
        "  of which beside env steps",
        "s",
        lambda r: r.get("policy_s", NAN) + r.get("steps_wall_s", NAN) - r.get("busy_wall_s", NAN),
    ),
    ("env steps (wall)", "s", lambda r: r.get("steps_wall_s", NAN)),
    ("  physics in eval (summed)", "s", lambda r: r.get("physics_s", NAN)),
    (
        "  env Python: IK, obs (summed)",
        "s",
        lambda r: r.get("env_step_s", NAN) - r.get("physics_s", NAN),
    ),
    ("recording", "s", lambda r: r.get("recording_s", NAN)),
    (
        "rest of the loop",
        "s",
        lambda r: r.get("loop_s", NAN) - r.get("accounted_wall_s", NAN),
    ),
    ("end", "s", lambda r: r.get("end_s", NAN)),
    ("control steps", "", lambda r: r["control_steps"]),
)


def _cell(values: list[float], unit: str) -> str:
    if any(math.isnan(v) for v in values):
        return "-"  # not measured for this configuration (a server's job)
    med = statistics.median(values)
    if unit == "":
        return f"{med:.0f}"
    if len(values) == 1:
        return f"{med:.2f}{unit}"
    return f"{med:.2f}{unit} ({min(values):.2f}-{max(values):.2f})"


def main(argv: list[str] | None = None) -> int:
    global ARGS
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        rest = argv[3:] if argv[2:3] == ["--"] else argv[2:]
        return child(Path(argv[1]), rest)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--configs", default="demo:1,demo:16,robomimic:16", help="AGENT[@server]:B,..."
    )
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robomimic_horizon", type=int, default=40)
    parser.add_argument("--horizon", type=int, default=None, help="every agent's (smoke runs)")
    parser.add_argument("--device", default=None, help="the policy's (eval's --device)")
    ARGS = parser.parse_args(argv)
    configs = []
    for item in ARGS.configs.split(","):
        name, _, batch = item.partition(":")
        if not batch.isdigit() or int(batch) < 1:
            parser.error(f"--configs takes AGENT:B items (B >= 1); got {item!r}")
        configs.append((name, int(batch)))
    print(f"CPU        {machine.cpu_model()}, {os.cpu_count()} cores, RAM {machine.ram_gib()}")
    print(
        f"versions   mujoco {machine.version('mujoco')}, torch {machine.version('torch')}, "
        f"numpy {machine.version('numpy')}"
    )
    print(f"commit     {machine.commit()}")
    print(f"load avg   {machine.load_average()} (1, 5, 15 min) at start")
    print(f"command    python {' '.join(sys.argv)}")
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        agents = {
            name: _agent(name.removesuffix(SERVED), tmp)
            for name in dict.fromkeys(n for n, _ in configs)
        }
        runs: dict[tuple[str, int], list[dict[str, float]]] = {c: [] for c in configs}
        for _ in range(ARGS.repeats):  # every configuration once per round: the same load
            for name, batch in configs:
                run = _serve if name.endswith(SERVED) else _evaluate
                runs[(name, batch)].append(run(*agents[name], batch, tmp))
    machine.section(
        f"{ARGS.episodes} episodes of lift_box, one worker, median (min-max) of "
        f"{ARGS.repeats}; load avg at the end {machine.load_average()}"
    )
    header = ["", *(f"{name}, B = {batch}" for name, batch in configs)]
    rows = [
        [label, *(_cell([fn(r) for r in runs[c]], unit) for c in configs)]
        for label, unit, fn in ROWS
    ]
    print(machine.table(header, rows))
    return 0


ARGS = argparse.Namespace()

if __name__ == "__main__":
    raise SystemExit(main())
