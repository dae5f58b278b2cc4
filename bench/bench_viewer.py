"""Benchmark of the live viewer: what publishing costs a worker, and what a browser gets.

Run from the repository root: `MUJOCO_GL=egl python bench/bench_viewer.py [--quick]
[--repeats N] [--seconds S]`. It prints the machine, the exact command and four tables:

1. Publish cost per call (`PosePublisher.publish`, real lift_box `MjData`, 57 bodies), in
   microseconds: a call the 30 Hz cap turns away (most calls: the simulation steps far
   faster than 30 Hz), a frame sent to a listening receiver (drained by a thread), and a
   frame sent to a port nobody listens on. Each repeat times `--calls` calls.

2. The feed's cost per control step: `--episodes` scripted-expert lift_box episodes are
   recorded (state before each step, action); then, state by state, an env without a feed
   and one published by an `EpisodeFeed` (30 Hz cap, inside an episode) are restored to
   the state (`reset_to`, untimed) and step the action, only `env.step` and the feed
   hook's `after_step` timed, the order alternating per state. The difference is small
   against the step's own jitter: read it with table 1.

3. Bytes per frame: the datagram of one frame per task, and what a connected websocket
   client receives per drawn frame (all of viser's messages: body positions and
   orientations, the overlay text), with the one-off scene (meshes) per client.

4. Frames per second delivered to a websocket client (a minimal client speaking viser's
   protocol, `tests/helpers/viser_client.py`): a real viewer on loopback, an expert episode
   stepped as fast as the CPU allows and published by an `EpisodeFeed`. Counted at the
   client: websocket messages that move a body that moves every frame
   (`/bodies/right_link7/group0`), over `--seconds` after the first one. Cases: feed capped
   at 30 Hz; feed uncapped (the viewer's 30 fps draw cap decides); two clients (the rate
   of each); a replay at 1x (20 recorded states per second).

5. Episode throughput of a job through the server (`--throughput_episodes` scripted-expert
   lift_box episodes, seed 0, one worker: this machine's default, cores - 1) with the
   viewer on and a websocket client connected, against a server with the viewer off, in
   the same run: two servers side by side, jobs alternating between them, time from
   `POST /api/jobs` to the job's end. Target: at most 5% slower.

Figures are medians over repeats with (min-max) beside them; the machine is shared, so
read the spread. No pass/fail: the exit status is 0 once everything was measured.
"""

from __future__ import annotations

import os

# Before mujoco is imported: it picks its GL backend at import time.
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import multiprocessing
import platform
import shlex
import socket
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import machine
import mujoco
import numpy as np

# The test helpers (the websocket client of the viewer tests: viser's wire protocol,
# decoded; a server in a thread), imported from the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from dexdash.api import Settings
from dexdash.env import make_env
from dexdash.io.hdf5 import DatasetWriter, EpisodeData
from dexdash.sim.tasks import make_expert, task_names
from dexdash.viz import EpisodeFeed, FrameMeta, PosePublisher, PoseReceiver, Viewer
from dexdash.viz.channel import frame_bytes, model_id
from tests.helpers.server import start_server
from tests.helpers.viser_client import ViserTestClient

MOVING_HANDLE = "/bodies/right_link7/group0"


def _median_spread(xs: Sequence[float], fmt: str) -> str:
    return f"{statistics.median(xs):{fmt}} ({min(xs):{fmt}}-{max(xs):{fmt}})"


def machine_lines() -> list[str]:
    import viser

    cores = os.cpu_count()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else cores
    return [
        f"CPU        {machine.cpu_model()}, {cores} cores ({usable} usable), "
        f"RAM {machine.ram_gib()}",
        f"OS         {platform.platform()}",
        f"Python     {platform.python_version()}  mujoco {mujoco.__version__}  "
        f"viser {viser.__version__}  mjviser {machine.version('mjviser')}",
        f"commit     {machine.commit()}",
        f"load avg   {machine.load_average()} (1, 5, 15 min) at start",
    ]


def _meta(env) -> FrameMeta:
    return FrameMeta("bench", 0, "w0", model_id(env.model_xml), env.serialize())


# -- 1. publish cost ----------------------------------------------------------------------


def _drain_in_child(conn, stop) -> None:
    """A listening viewer end in another process (as in the server): bind, say where, drain."""
    with PoseReceiver() as receiver:
        conn.send(receiver.address)
        while not stop.is_set():
            receiver.recv(0.05)


def _time_calls(publisher: PosePublisher, meta: FrameMeta, data, calls: int) -> float:
    t0 = time.perf_counter()
    for step in range(calls):
        publisher.publish(meta, data, step=step)
    return (time.perf_counter() - t0) / calls * 1e6


def bench_publish(*, repeats: int, calls: int) -> list[list[str]]:
    env = make_env("lift_box")
    meta = _meta(env)
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    stop = ctx.Event()
    drainer = ctx.Process(target=_drain_in_child, args=(child, stop), daemon=True)
    drainer.start()
    listening = tuple(parent.recv())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        nobody = probe.getsockname()
    cases = (
        ("turned away by the 30 Hz cap", listening, 30.0),
        ("sent, receiver listening (other process)", listening, float("inf")),
        ("sent, nobody listening", nobody, float("inf")),
    )
    rows = []
    for name, address, max_hz in cases:
        times = []
        with PosePublisher(address, max_hz=max_hz) as publisher:
            publisher.publish(meta, env.data, step=0, force=True)  # then the cap holds
            for r in range(repeats + 1):
                us = _time_calls(publisher, meta, env.data, calls)
                if r > 0:
                    times.append(us)
            sent, dropped = publisher.sent, publisher.dropped
        rows.append([name, _median_spread(times, ".2f"), f"{sent}", f"{dropped}"])
    stop.set()
    drainer.join()
    env.close()
    return rows


# -- 2. feed cost per step ----------------------------------------------------------------


def _record(env, seed: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The states before each step of one expert episode, and the actions taken."""
    env.seed(seed)
    obs = env.reset()
    expert = make_expert(env)
    expert.start_episode()
    states, actions = [], []
    for _ in range(env.task.default_horizon):
        action = expert(obs)
        states.append(env.get_state()["states"])
        actions.append(action)
        obs, _, done, _ = env.step(action)
        if done:
            break
    return states, actions


def bench_feed_step(*, repeats: int, episodes: int) -> list[str]:
    plain = make_env("lift_box")
    watched = make_env("lift_box")
    recorded = [_record(plain, seed) for seed in range(episodes)]
    n_steps = sum(len(states) for states, _ in recorded)
    plain_ms, watched_ms = [], []
    with (
        PoseReceiver() as receiver,
        EpisodeFeed(receiver.address, worker="w0") as feed,
        feed.episode(watched, job_id="bench", episode_index=0) as hook,
    ):
        for r in range(repeats + 1):  # repeat 0 is the warm-up
            sums = {"plain": 0.0, "watched": 0.0}
            k = 0
            for states, actions in recorded:
                for state, action in zip(states, actions, strict=True):
                    k += 1
                    for which in ("plain", "watched") if k % 2 else ("watched", "plain"):
                        env = plain if which == "plain" else watched
                        env.reset_to({"states": state})  # untimed; not published
                        t0 = time.perf_counter()
                        _, reward, _, info = env.step(action)
                        if env is watched:
                            hook.after_step(env, k, reward, info)
                        sums[which] += time.perf_counter() - t0
                while receiver.recv(0.0) is not None:
                    pass
            if r > 0:
                plain_ms.append(sums["plain"] / n_steps * 1e3)
                watched_ms.append(sums["watched"] / n_steps * 1e3)
    plain.close()
    watched.close()
    extra_us = [(w - p) * 1e3 for w, p in zip(watched_ms, plain_ms, strict=True)]
    return [
        str(n_steps),
        _median_spread(plain_ms, ".3f"),
        _median_spread(watched_ms, ".3f"),
        _median_spread(extra_us, ".1f"),
        f"{feed.publisher.sent}",
    ]


# -- 3 and 4. what a client receives ------------------------------------------------------


def _write_recording(runs_dir: Path, steps: int = 400) -> Path:
    """A long recording (the expert, then holding on): its replay outlasts the window."""
    env = make_env("lift_box")
    env.seed(0)
    obs = env.reset()
    expert = make_expert(env)
    expert.start_episode()
    states, actions, rewards = [], [], []
    for _ in range(steps):
        action = expert(obs)
        states.append(env.get_state()["states"])
        obs, reward, _, _ = env.step(action)
        actions.append(action)
        rewards.append(reward)
    dones = np.zeros(steps, dtype=np.int64)
    dones[-1] = 1
    path = runs_dir / "benchjob" / "episodes" / "episode_0000.hdf5"
    path.parent.mkdir(parents=True)
    with DatasetWriter(path, env_args=env.serialize()) as writer:
        writer.write_episode(
            0, EpisodeData(np.array(actions), np.array(states), np.array(rewards), dones)
        )
    env.close()
    return path


class _Stepper:
    """An expert episode stepped as fast as the CPU allows, published by a feed, in a thread;
    restarted from its seed whenever it ends, so the robot keeps moving."""

    def __init__(self, address: tuple[str, int], max_hz: float) -> None:
        self.env = make_env("lift_box")
        self.feed = EpisodeFeed(address, worker="w0", max_hz=max_hz)
        self.steps = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        index = 0
        while not self._stop.is_set():
            with self.feed.episode(self.env, job_id="benchjob", episode_index=index) as hook:
                obs = self.env.reset()
                hook.after_reset(self.env)
                expert = make_expert(self.env)
                expert.start_episode()
                for step in range(self.env.task.default_horizon):
                    if self._stop.is_set():
                        break
                    obs, reward, done, info = self.env.step(expert(obs))
                    hook.after_step(self.env, step, reward, info)
                    self.steps += 1
                    if done:
                        break

    def __enter__(self) -> _Stepper:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join()
        self.feed.close()
        self.env.close()


def _measure(clients: list[ViserTestClient], seconds: float) -> list[tuple[float, float, int]]:
    """Per client: (frames/s, websocket bytes per frame, scene bytes) over `seconds` after
    each client's first pose update of the moving handle."""
    for c in clients:
        c.wait_for(lambda c: any(n == MOVING_HANDLE for _, n, _ in c.pose_updates), 60)
    starts = []
    for c in clients:
        with c.lock:
            starts.append((len(c.pose_updates), c.bytes_received, time.monotonic()))
    time.sleep(seconds)
    out = []
    for c, (n0, b0, t0) in zip(clients, starts, strict=True):
        with c.lock:
            frames = sum(1 for _, n, _ in c.pose_updates[n0:] if n == MOVING_HANDLE)
            nbytes = c.bytes_received - b0
            elapsed = time.monotonic() - t0
            scene = c.scene_bytes or 0
        out.append((frames / elapsed, nbytes / max(frames, 1), scene))
    return out


def bench_delivery(*, repeats: int, seconds: float) -> list[list[str]]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        runs_dir = Path(tmp)
        _write_recording(runs_dir)
        cases = (
            ("live, feed capped at 30 Hz", 30.0, 1, False),
            ("live, feed uncapped", float("inf"), 1, False),
            ("live, feed capped at 30 Hz, 2 clients", 30.0, 2, False),
            ("replay at 1x", None, 1, True),
        )
        for name, max_hz, n_clients, replay in cases:
            fps, bpf, scene = [], [], []
            for _ in range(repeats):
                with Viewer(port=0, runs_dir=runs_dir) as viewer:
                    clients = [ViserTestClient(viewer.port) for _ in range(n_clients)]
                    if replay:
                        viewer.show("benchjob", 0)
                        measured = _measure(clients, seconds)
                    else:
                        with _Stepper(viewer.channel_address, max_hz):
                            measured = _measure(clients, seconds)
                    for c in clients:
                        c.close()
                fps += [m[0] for m in measured]
                bpf += [m[1] for m in measured]
                scene += [m[2] for m in measured]
            rows.append(
                [
                    name,
                    _median_spread(fps, ".1f"),
                    _median_spread(bpf, ".0f"),
                    f"{statistics.median(scene) / 1024:.0f}",
                ]
            )
    return rows


def datagram_rows() -> list[list[str]]:
    rows = []
    for task in task_names():
        env = make_env(task)
        meta = _meta(env)
        nbytes = frame_bytes(env.model.nbody, len(meta.encode()))
        rows.append([task, str(env.model.nbody), str(nbytes), str(len(meta.encode()))])
        env.close()
    return rows


def _job_seconds(url: str, episodes: int) -> float:
    import httpx

    body = {"agent": "expert", "env": "lift_box", "n_rollouts": episodes, "seed": 0}
    with httpx.Client(base_url=url, timeout=120) as client:
        t0 = time.perf_counter()
        job_id = client.post("/api/jobs", json=body).json()["id"]
        while (job := client.get(f"/api/jobs/{job_id}").json())["status"] not in (
            "completed",
            "failed",
            "cancelled",
        ):
            time.sleep(0.02)  # 20 ms polls: under 1% of a job of several seconds
        elapsed = time.perf_counter() - t0
    if job["status"] != "completed":
        raise RuntimeError(f"job {job_id} {job['status']}: {job['error']}")
    return elapsed


def bench_throughput(*, repeats: int, episodes: int) -> list[list[str]]:
    with tempfile.TemporaryDirectory(prefix="dexdash-bench-viewer-") as tmp:
        servers = {
            on: start_server(
                Settings(runs_dir=Path(tmp) / f"runs-{on}", workers=1, viewer=on, viser_port=0)
            )
            for on in (True, False)
        }
        try:
            with servers[True].client(token=None) as c:
                port = c.get("/api/viewer").json()["port"]
            client = ViserTestClient(port)
            times: dict[bool, list[float]] = {True: [], False: []}
            frames_before = len(client.pose_updates)
            for i in range(repeats + 1):
                order = (True, False) if i % 2 == 0 else (False, True)
                pair = {on: _job_seconds(servers[on].url, episodes) for on in order}
                if i == 0:
                    continue  # warm-up: the workers load the job's env the first time
                for on, seconds in pair.items():
                    times[on].append(seconds)
            delivered = len(client.pose_updates) - frames_before
            client.close()
        finally:
            for server in servers.values():
                server.stop()
    ratios = [a / b for a, b in zip(times[True], times[False], strict=True)]
    return [
        [
            f"{episodes}",
            _median_spread(times[True], ".2f"),
            _median_spread(times[False], ".2f"),
            _median_spread(ratios, ".3f"),
            f"{delivered}",
        ]
    ]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Benchmark the dexdash live viewer.")
    parser.add_argument("--quick", action="store_true", help="smoke run: 2 repeats, 2 s")
    parser.add_argument("--repeats", type=int, default=None, help="repeats (default 3)")
    parser.add_argument(
        "--seconds", type=float, default=None, help="measuring window per case (default 5)"
    )
    parser.add_argument(
        "--calls", type=int, default=20_000, help="publish calls per repeat (default 20000)"
    )
    parser.add_argument(
        "--episodes", type=int, default=None, help="expert episodes in table 2 (default 5)"
    )
    parser.add_argument(
        "--throughput_episodes",
        type=int,
        default=None,
        help="episodes per job in table 5 (default 30)",
    )
    args = parser.parse_args(argv)
    if args.repeats is None:
        args.repeats = 2 if args.quick else 3
    if args.episodes is None:
        args.episodes = 2 if args.quick else 5
    if args.seconds is None:
        args.seconds = 2.0 if args.quick else 5.0
    if args.throughput_episodes is None:
        args.throughput_episodes = 6 if args.quick else 30
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    print("dexdash viewer benchmark")
    print(
        "command    "
        + f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')} "
        + shlex.join(["python", *sys.argv])
    )
    for line in machine_lines():
        print(line)
    print(
        f"settings   repeats {args.repeats} (+1 warm-up for 1 and 2), {args.calls} calls per "
        f"publish repeat, {args.seconds:g} s per delivery window"
    )

    machine.section("1. PosePublisher.publish, microseconds per call (lift_box, 57 bodies)")
    rows = bench_publish(repeats=args.repeats, calls=args.calls)
    print(machine.table(["case", "us/call median (min-max)", "sent", "dropped"], rows))

    machine.section(
        "2. env.step with and without an EpisodeFeed (30 Hz cap), lift_box expert episode"
    )
    row = bench_feed_step(repeats=args.repeats, episodes=args.episodes)
    print(
        machine.table(
            ["steps", "ms/step plain", "ms/step with feed", "feed us/step", "frames sent"],
            [row],
        )
    )

    machine.section("3a. datagram per frame")
    print(machine.table(["task", "bodies", "bytes/frame", "of which meta"], datagram_rows()))

    machine.section(f"3b/4. delivered to websocket clients, {args.seconds:g} s windows")
    rows = bench_delivery(repeats=args.repeats, seconds=args.seconds)
    print(
        machine.table(
            ["case", "frames/s per client", "ws bytes/frame", "scene KiB per client"],
            rows,
        )
    )

    machine.section("5. a job through the server: viewer on with a client connected vs viewer off")
    rows = bench_throughput(repeats=args.repeats, episodes=args.throughput_episodes)
    print(
        machine.table(
            ["episodes", "viewer on (s)", "viewer off (s)", "on / off", "frames at the client"],
            rows,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
