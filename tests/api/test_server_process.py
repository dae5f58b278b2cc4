"""`dexdash serve` as a real process: killed with SIGKILL mid-job and started again, the job
finishes with every episode exactly once; SIGTERM stops it cleanly."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from dexdash.jobs.store import Store
from tests.helpers.server import serve_process, wait_for_job
from tests.helpers.waiting import wait_for

# Episodes that hold still for their whole horizon (a few seconds), so that some are
# running, far from their end, when the server is killed.
HORIZON = 1500
N_EPISODES = 4  # the demos of the hold dataset


def _children(pid: int) -> set[int]:
    """The live child processes of `pid` (the worker pool's processes, for a server)."""
    pids = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            pids |= {int(p) for p in (task / "children").read_text().split()}
    return pids


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for pid in pids:
        with contextlib.suppress(OSError):
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            if state != "Z":
                alive.add(pid)
    return alive


def _body(dataset: Path) -> dict:
    return {"agent": f"replay:{dataset}", "n_rollouts": N_EPISODES, "horizon": HORIZON}


def test_a_server_killed_mid_job_finishes_it_after_a_restart(tmp_path, hold_dataset):
    runs_dir = tmp_path / "runs"
    with serve_process(runs_dir) as (process, client):
        job_id = client.post("/api/jobs", json=_body(hold_dataset)).json()["id"]

        # Episodes 0 and 1 run side by side and end together; once both have, 2 and 3 have
        # just started: the kill lands far from their end.
        def some_done_some_running() -> bool:
            progress = client.get(f"/api/jobs/{job_id}").json()["progress"]
            return progress["completed"] >= 2 and progress["running"] >= 1

        wait_for(some_done_some_running, 120, "two episodes completed and another running")
        process.send_signal(signal.SIGKILL)
        process.wait(30)

    with Store(runs_dir / "dexdash.sqlite") as store:
        before = {e.index: e for e in store.episodes(job_id)}
    done_before = {i for i, e in before.items() if e.status == "completed"}
    # Started but not finished: still `running`, or already put back in the queue by its
    # orphaned worker, which stops at its next control step once its server is gone.
    cut_short = {i for i, e in before.items() if e.status != "completed" and e.attempts >= 1}
    assert done_before and cut_short

    with serve_process(runs_dir) as (process, client):
        job = wait_for_job(client, job_id, 240)
        assert job["status"] == "completed", job["error"]
        episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert [e["index"] for e in episodes] == list(range(N_EPISODES))
    assert all(e["status"] == "completed" for e in episodes)
    for e in episodes:
        if e["index"] in done_before:  # never run again
            assert e["attempts"] == before[e["index"]].attempts
            assert e["finished_at"] == before[e["index"]].finished_at
        if e["index"] in cut_short:  # run again from the start
            assert e["attempts"] == before[e["index"]].attempts + 1
    assert job["stats"]["Num_Episode"] == N_EPISODES
    files = {p.name for p in (runs_dir / job_id / "episodes").iterdir()}
    assert files == {f"episode_{i:04d}.hdf5" for i in range(N_EPISODES)}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_stops_taking_work_and_shuts_down_cleanly(tmp_path, hold_dataset, sig):
    runs_dir = tmp_path / "runs"
    with serve_process(runs_dir) as (process, client):
        job_id = client.post("/api/jobs", json=_body(hold_dataset)).json()["id"]
        wait_for(
            lambda: client.get(f"/api/jobs/{job_id}").json()["progress"]["running"] >= 1,
            120,
            "a running episode",
        )
        workers = _children(process.pid)
        assert len(workers) >= 2
        process.send_signal(sig)
        # uvicorn shuts down, then re-raises the signal (the exit status a shell expects).
        assert process.wait(60) in (0, -sig), process.stderr.read()
        log = process.stderr.read()
        assert "Application shutdown complete" in log and "Traceback" not in log
    with Store(runs_dir / "dexdash.sqlite") as store:
        episodes = store.episodes(job_id)
    # Running episodes got the grace period, then went back to the queue; none is lost.
    assert not [e for e in episodes if e.status == "running"]
    assert {e.status for e in episodes} <= {"completed", "queued"}
    assert [e for e in episodes if e.status == "queued"]
    wait_for(lambda: not _alive(workers), 10, "the workers to end with the server")


def test_serve_prints_the_dashboard_url_with_the_port_it_bound(tmp_path):
    """`DEXDASH_PORT=0` binds any free port: the printed URL has that port, and answers."""
    env = {**os.environ, "MUJOCO_GL": "egl", "DEXDASH_PORT": "0"}
    env.pop("DEXDASH_TOKEN", None)
    process = subprocess.Popen(
        [sys.executable, "-m", "dexdash", "serve", "--workers", "1", "--no_viewer",
         "--runs_dir", str(tmp_path / "runs"), "--min_free_mb", "1"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert process.stderr is not None
        lines: list[str] = []
        while not any("dashboard at" in line for line in lines):
            line = process.stderr.readline()
            assert line, f"the server exited: {''.join(lines)}"
            lines.append(line)
        url = re.search(r"dashboard at (http://\S+/) ", lines[-1]).group(1)
        assert not url.endswith(":0/") and not url.endswith(":8000/")
        assert httpx.get(f"{url}api/health", timeout=30).json()["status"] == "ok"
    finally:
        process.kill()
        process.wait(30)
