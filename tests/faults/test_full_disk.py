"""A real full disk: `dexdash serve` (a process of its own, spawned workers) with its runs
directory on a small tmpfs that the test fills mid-job and frees again, then a restart on
the full disk. Mounting needs root (CI runs as root); elsewhere these tests are skipped
with the reason."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import h5py
import httpx
import pytest

from tests.helpers.server import serve_process
from tests.helpers.waiting import wait_for

N_EPISODES = 24
JOB = {
    "agent": "expert",
    "env": "lift_box",
    "n_rollouts": N_EPISODES,
    "horizon": 200,  # an episode's HDF5 file is about 320 kB
    "seed": 0,
    "video": True,
    "camera_names": ["agentview"],
    "camera_height": 64,
    "camera_width": 64,
}
MIN_FREE = ("--min_free_mb", "1")


@pytest.fixture
def small_disk(tmp_path) -> Iterator[Path]:
    """A 32 MB tmpfs of this test's own."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root (CI runs the suite as root)")
    mount = tmp_path / "small"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=32m", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(disk: Path, *, leave_kb: int = 0) -> Path:
    """Write a file until the disk has no byte left, then give back `leave_kb`."""
    filler = disk / "filler"
    with open(filler, "wb", buffering=0) as f:
        for chunk in (1 << 20, 1 << 12, 1):
            with contextlib.suppress(OSError):
                while True:
                    f.write(b"\0" * chunk)
    assert os.statvfs(disk).f_bavail == 0
    if leave_kb:
        os.truncate(filler, filler.stat().st_size - leave_kb * 1024)
    return filler


def _health(client: httpx.Client) -> dict:
    return client.get("/api/health").json()


def _stop(process: subprocess.Popen) -> None:
    """Stop the server as Ctrl-C does, and wait for it."""
    process.send_signal(signal.SIGINT)
    process.wait(60)


def test_a_full_disk_mid_job_pauses_it_and_it_completes_once_space_is_back(small_disk):
    runs = small_disk / "runs"
    with serve_process(runs, *MIN_FREE, "--no_viewer") as (process, client):
        job_id = client.post("/api/jobs", json=JOB).json()["id"]

        def progress() -> dict:
            return client.get(f"/api/jobs/{job_id}").json()["progress"]

        wait_for(lambda: progress()["completed"] >= 3, 120, "three episodes to complete")
        wait_for(lambda: progress()["running"] == 2, 60, "both workers to run an episode")
        # Room for the store to record what happens, none for an episode's files.
        filler = _fill(small_disk, leave_kb=150)

        wait_for(lambda: _health(client)["status"] == "disk_full", 30, "the disk state")
        health = _health(client)
        assert health["disk"]["free_mb"] < 1 and health["disk"]["ok"] is False
        assert health["supervisor"]["alive"]
        refused = client.post("/api/jobs", json={**JOB, "n_rollouts": 1})
        assert refused.status_code == 507, refused.text
        assert "no space left in RUNS_DIR" in refused.json()["detail"]
        # The running episodes find no space for their files: back in the queue, with the
        # reason; nothing new starts.
        wait_for(lambda: progress()["running"] == 0, 120, "the running episodes to end")
        job = client.get(f"/api/jobs/{job_id}").json()
        assert job["status"] in ("running", "queued")
        assert job["progress"]["completed"] < N_EPISODES and job["progress"]["failed"] == 0
        assert job["waiting"].startswith("waiting for disk space: no space left in RUNS_DIR")
        episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
        requeued = [e for e in episodes if e["status"] == "queued" and e["error"]]
        assert requeued, episodes
        assert all(e["error"].startswith("no space left in RUNS_DIR") for e in requeued)
        completed = [e for e in episodes if e["status"] == "completed"]
        for episode in completed:  # intact, and readable on the full disk
            with h5py.File(runs / job_id / episode["artifacts"]["hdf5"]) as f:
                assert f[f"data/demo_{episode['index']}"]["actions"].shape[1] == 46

        filler.unlink()  # space is back: the job goes on by itself
        wait_for(lambda: _health(client)["status"] == "ok", 30, "the disk state to clear")
        done = wait_for(
            lambda: (j := client.get(f"/api/jobs/{job_id}").json())["status"] == "completed" and j,
            300,
            "the job to complete",
        )
        assert done["progress"]["completed"] == N_EPISODES and done["waiting"] is None
        episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
        assert [e["index"] for e in episodes] == list(range(N_EPISODES))
        assert all(e["status"] == "completed" and e["attempts"] == 1 for e in episodes), episodes
        hdf5s = sorted((runs / job_id / "episodes").glob("*.hdf5"))
        assert len(hdf5s) == N_EPISODES
        assert not list((runs / job_id).rglob("*.tmp"))
        stats = client.get(f"/api/jobs/{job_id}").json()["stats"]
        assert stats["Num_Episode"] == N_EPISODES
        err = ""
        _stop(process)
        err = process.stderr.read()
    assert "handle is closed" not in err and "Traceback" not in err, err


def test_a_server_started_on_a_full_disk_is_read_only_until_space_is_back(small_disk):
    runs = small_disk / "runs"
    with serve_process(runs, *MIN_FREE, "--no_viewer") as (process, client):
        job = client.post("/api/jobs", json={**JOB, "n_rollouts": 2}).json()
        wait_for(
            lambda: client.get(f"/api/jobs/{job['id']}").json()["status"] == "completed",
            120,
            "the first job",
        )
        _stop(process)
    filler = _fill(small_disk)
    with serve_process(runs, *MIN_FREE, "--no_viewer") as (process, client):
        health = _health(client)
        assert health["status"] == "read_only", health
        assert "the server is read-only" in health["read_only"]
        past = client.get(f"/api/jobs/{job['id']}").json()
        assert past["status"] == "completed" and past["stats"]["Num_Episode"] == 2
        artifacts = client.get(f"/api/jobs/{job['id']}/artifacts").json()["data"]
        video = next(a for a in artifacts if a["name"].endswith(".mp4"))
        assert client.get(f"/api/jobs/{job['id']}/artifacts/{video['name']}").status_code == 200
        assert "dexdash" in client.get("/").text  # the page
        refused = client.post("/api/jobs", json={**JOB, "n_rollouts": 1})
        assert refused.status_code == 507 and "read-only" in refused.json()["detail"]

        filler.unlink()
        wait_for(lambda: _health(client)["status"] == "ok", 60, "the server to take work")
        new = client.post("/api/jobs", json={**JOB, "n_rollouts": 2})
        assert new.status_code == 201, new.text
        wait_for(
            lambda: client.get(f"/api/jobs/{new.json()['id']}").json()["status"] == "completed",
            120,
            "the job after space came back",
        )
