"""Benchmark of the job server: API latency under load, job throughput, worker memory.

Run from the repository root:
`MUJOCO_GL=egl python bench/bench_server.py [--jobs 1000] [--clients 20] [--repeats 5]`.
It prints the machine, the exact command and three tables.

1. API latency: a real server (uvicorn in a thread of this process, `--server_workers`
   spawned workers) whose store holds `--jobs` jobs (written to the store, and cancelled,
   before the server starts: they stay stored without running), and `--clients` threads, each
   with its own HTTP connection, all at once: `GET /api/jobs` (the first page of 50, with
   each job's progress) `--gets` times each, then `POST /api/jobs` (a one-episode,
   one-step `expert` job: the spec is validated and the agent loaded, as every submit
   does) `--posts` times each. Median and p99 of the per-request latencies.
2. Throughput: the same `--episodes`-episode job (the `expert` on `lift_box`, seed 0, to
   success or the horizon) through the server (POST to the final job event, the server's
   N workers already started) and through `dexdash.evaluate(..., workers=N)` (this
   process and N-1 spawned ones: what `dexdash eval --workers N` runs), N =
   `--server_workers`, alternating which goes first, `--repeats` pairs after one warm-up
   pair. Target: server / eval at most 1.1.
3. Resident memory (VmRSS) of each server worker once it has run an `expert` job, and
   once it has run a job of the bundled `demo` diffusion policy (torch loaded).
4. Submissions that hang: `--hanging` clients submit jobs whose agent is a URL on a port that
   accepts connections and never answers (the server allows the host), all at once; while
   they wait, `GET /api/health` is timed every 50 ms for `--health_s` seconds. Target: its
   p95 well under a second.

The machine may be shared: the load average is printed before each part. The exit status
is 0 once everything was measured, whatever the figures.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test helpers
from bench_env import command_line, machine_lines
from machine import load_average as machine_load

import dexdash
from dexdash.api import Settings
from dexdash.jobs.records import new_job
from dexdash.jobs.store import Store
from tests.helpers.server import start_server

TASK = "lift_box"


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[k]


def _concurrently(n_clients: int, url: str, work) -> list[float]:
    """Run `work(client)` in `n_clients` threads at once; every request's latency."""
    latencies: list[float] = []
    lock = threading.Lock()
    start = threading.Barrier(n_clients)

    def run() -> None:
        with httpx.Client(base_url=url, timeout=120) as client:
            client.get("/api/health")  # connect before the clock starts
            start.wait()
            mine = work(client)
        with lock:
            latencies.extend(mine)

    threads = [threading.Thread(target=run) for _ in range(n_clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return latencies


def _timed(client: httpx.Client, n: int, method: str, path: str, **kwargs) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        response = client.request(method, path, **kwargs)
        out.append(time.perf_counter() - t0)
        if response.status_code >= 400:
            raise RuntimeError(f"{method} {path}: {response.status_code} {response.text}")
    return out


def store_jobs(store_path: Path, n: int) -> None:
    """`n` cancelled jobs in the store (before a server opens it: no worker claims them)."""
    store_path.parent.mkdir(parents=True, exist_ok=True)
    with Store(store_path) as store:
        for _ in range(n):
            job = store.create_job(new_job({"agent": "expert"}, n_episodes=4, seeds=[0, 1, 2, 3]))
            store.cancel_job(job.id)


def api_latency(args: argparse.Namespace, url: str) -> None:
    with httpx.Client(base_url=url) as client:
        stored = client.get("/api/jobs", params={"limit": 1}).json()["count"]
    print(f"\n1. API latency: {stored} jobs stored, {args.clients} concurrent clients")
    print(f"load avg {machine_load()}")
    gets = _concurrently(args.clients, url, lambda c: _timed(c, args.gets, "GET", "/api/jobs"))
    body = {"agent": "expert", "env": TASK, "n_rollouts": 1, "horizon": 1, "seed": 0}
    posts = _concurrently(
        args.clients, url, lambda c: _timed(c, args.posts, "POST", "/api/jobs", json=body)
    )
    print("| request | n | median (ms) | p99 (ms) | max (ms) |")
    print("|---|---|---|---|---|")
    for name, values in (("GET /api/jobs", gets), ("POST /api/jobs", posts)):
        print(
            f"| {name} | {len(values)} | {statistics.median(values) * 1e3:.1f} | "
            f"{_percentile(values, 99) * 1e3:.1f} | {max(values) * 1e3:.1f} |"
        )


def _server_job(url: str, body: dict) -> float:
    with httpx.Client(base_url=url, timeout=120) as client:
        t0 = time.perf_counter()
        job_id = client.post("/api/jobs", json=body).json()["id"]
        while True:  # 20 ms polls: at most 1% of a several-second job
            job = client.get(f"/api/jobs/{job_id}").json()
            if job["status"] in ("completed", "failed", "cancelled"):
                break
            time.sleep(0.02)
        elapsed = time.perf_counter() - t0
    if job["status"] != "completed":
        raise RuntimeError(f"job {job_id} {job['status']}: {job['error']}")
    return elapsed


def _eval_run(body: dict, workers: int) -> float:
    t0 = time.perf_counter()
    dexdash.evaluate(
        agent=body["agent"],
        env=body["env"],
        n_rollouts=body["n_rollouts"],
        seed=body["seed"],
        workers=workers,
        progress=False,
    )
    return time.perf_counter() - t0


def throughput(args: argparse.Namespace, url: str) -> None:
    n = args.server_workers
    body = {"agent": "expert", "env": TASK, "n_rollouts": args.episodes, "seed": 0}
    print(
        f"\n2. A {args.episodes}-episode expert job: server ({n} workers) vs evaluate(workers={n})"
    )
    print(f"load avg {machine_load()}")
    server_s, eval_s = [], []
    for i in range(args.repeats + 1):
        pair = [("server", lambda: _server_job(url, body)), ("eval", lambda: _eval_run(body, n))]
        if i % 2:
            pair.reverse()
        times = {name: run() for name, run in pair}
        if i == 0:
            continue  # warm-up
        server_s.append(times["server"])
        eval_s.append(times["eval"])
        print(f"  pair {i}: server {times['server']:.2f} s, eval {times['eval']:.2f} s "
              f"(load {machine_load()})")  # fmt: skip
    ratios = [s / e for s, e in zip(server_s, eval_s, strict=True)]
    print("| server (s) | eval (s) | server / eval |")
    print("|---|---|---|")
    print(
        f"| {statistics.median(server_s):.2f} ({min(server_s):.2f}-{max(server_s):.2f}) | "
        f"{statistics.median(eval_s):.2f} ({min(eval_s):.2f}-{max(eval_s):.2f}) | "
        f"{statistics.median(ratios):.3f} ({min(ratios):.3f}-{max(ratios):.3f}) |"
    )


def _rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def worker_memory(args: argparse.Namespace, url: str) -> None:
    print("\n3. Resident memory per server worker (VmRSS, MiB)")
    rows = []
    for agent, env in (("expert", TASK), ("demo", None)):
        body = {"agent": agent, "n_rollouts": args.server_workers * 2, "horizon": 20, "seed": 0}
        if env:
            body["env"] = env
        _server_job(url, body)
        with httpx.Client(base_url=url) as client:
            pids = [w["pid"] for w in client.get("/api/health").json()["workers"]]
        rows.append((agent, [_rss_mib(p) for p in pids]))
    print("| after a job of | per worker (MiB) |")
    print("|---|---|")
    for agent, values in rows:
        print(f"| {agent} | {', '.join(f'{v:.0f}' for v in values)} |")


def hanging_submissions(args: argparse.Namespace, url: str) -> None:
    print(f"\n4. GET /api/health while {args.hanging} submissions wait on a URL that never answers")
    print(f"load avg {machine_load()}")
    import socket

    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(1024)
        port = silent.getsockname()[1]
        answered: list[int] = []

        def submit(i: int) -> None:
            body = {"agent": f"http://127.0.0.1:{port}/{i}.pth", "env": TASK, "n_rollouts": 1}
            with httpx.Client(base_url=url, timeout=300) as client:
                answered.append(client.post("/api/jobs", json=body).status_code)

        threads = [threading.Thread(target=submit, args=(i,)) for i in range(args.hanging)]
        for t in threads:
            t.start()
        time.sleep(0.5)  # let every submission reach the server
        latencies = []
        with httpx.Client(base_url=url, timeout=60) as client:
            deadline = time.monotonic() + args.health_s
            while time.monotonic() < deadline:
                latencies.append(_timed(client, 1, "GET", "/api/health")[0])
                time.sleep(0.05)
        waiting = args.hanging - len(answered)
        for t in threads:
            t.join()
    print("| GET /api/health | n | median (ms) | p95 (ms) | max (ms) | submissions still waiting |")
    print("|---|---|---|---|---|---|")
    print(
        f"| while they wait | {len(latencies)} | {statistics.median(latencies) * 1e3:.1f} | "
        f"{_percentile(latencies, 95) * 1e3:.1f} | {max(latencies) * 1e3:.1f} | "
        f"{waiting} of {args.hanging} |"
    )
    codes = {c: answered.count(c) for c in sorted(set(answered))}
    print(f"the submissions' answers, once their time was up: {codes}")


PARTS = {1: api_latency, 2: throughput, 3: worker_memory, 4: hanging_submissions}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=1000, help="jobs stored (default 1000)")
    parser.add_argument("--clients", type=int, default=20, help="concurrent clients (20)")
    parser.add_argument("--gets", type=int, default=25, help="GETs per client (25)")
    parser.add_argument("--posts", type=int, default=5, help="POSTs per client (5)")
    parser.add_argument("--episodes", type=int, default=32, help="episodes of the job (32)")
    parser.add_argument("--server_workers", type=int, default=2, help="N (default 2)")
    parser.add_argument("--repeats", type=int, default=5, help="measured pairs (5)")
    parser.add_argument("--hanging", type=int, default=50, help="hanging submissions (50)")
    parser.add_argument("--health_s", type=float, default=10.0, help="health timed for (10 s)")
    parser.add_argument("--parts", default="1,2,3,4", help="which parts to run (1,2,3,4)")
    args = parser.parse_args(argv)
    print("\n".join(machine_lines()))
    print(f"command    {command_line()}")
    parts = {int(p) for p in args.parts.split(",")}
    with tempfile.TemporaryDirectory(prefix="dexdash-bench-server-") as tmp:
        for part in sorted(parts):
            settings = Settings(
                runs_dir=Path(tmp) / f"runs-{part}",
                workers=args.server_workers,
                shutdown_grace_s=0.0,
                viser_port=0,
                allow_agent_urls=("127.0.0.1",) if part == 4 else (),
            )
            if part == 1:
                store_jobs(settings.store_path, args.jobs)
            server = start_server(settings)
            try:
                PARTS[part](args, server.url)
            finally:
                server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
