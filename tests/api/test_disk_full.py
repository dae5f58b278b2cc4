"""A real server (uvicorn on a loopback port, spawned workers) whose disk is below its
`--min_free_mb`, and one that starts on a store it cannot write (the store's commits fail
in this process, as on a full disk): 507s, the health report, the job's reason, the page's
banner, and work that resumes by itself."""

from __future__ import annotations

from pathlib import Path

import pytest

from dexdash.api import Settings
from dexdash.io import faults
from dexdash.jobs.store import Store
from tests.helpers.jobs import add_job
from tests.helpers.server import start_server, wait_for_job
from tests.helpers.waiting import wait_for

JOB = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 20}


def _settings(runs_dir: Path, **kwargs) -> Settings:
    return Settings(
        runs_dir=runs_dir, workers=1, viewer=False, shutdown_grace_s=0.0, events_poll_s=0.05,
        **kwargs,
    )  # fmt: skip


@pytest.fixture
def full_server(tmp_path):
    """A server whose runs directory has less free space than it keeps (any real disk
    has less than 10**9 MB), with one job queued before it started."""
    runs_dir = tmp_path / "runs"
    runs_dir.mkdir()
    with Store(runs_dir / "dexdash.sqlite") as store:
        job_id = add_job(store, "expert", 2, horizon=20)
    running = start_server(_settings(runs_dir, min_free_mb=10**9))
    yield running, job_id
    running.stop()


def test_below_min_free_mb_the_server_says_so_and_refuses_new_work(full_server, browser):
    server, job_id = full_server
    with server.client() as client:
        health = client.get("/api/health").json()
        assert health["status"] == "disk_full"
        assert health["disk"]["ok"] is False and health["disk"]["min_free_mb"] == 10**9
        assert "MB free, below the server's --min_free_mb" in health["disk"]["reason"]
        assert health["supervisor"]["alive"] and health["supervisor"]["heartbeat_age_s"] < 10
        response = client.post("/api/jobs", json=JOB)
        assert response.status_code == 507, response.text
        assert "new jobs are refused until space is freed" in response.json()["detail"]
        upload = client.post("/api/checkpoints", params={"name": "m.pth"}, content=b"x" * 10)
        assert upload.status_code == 507 and "uploads are refused" in upload.json()["detail"]
        job = client.get(f"/api/jobs/{job_id}").json()
        assert job["status"] == "queued" and job["progress"]["queued"] == 2  # not claimed
        assert job["waiting"].startswith("waiting for disk space: no space left in RUNS_DIR")
        listed = client.get("/api/jobs").json()["data"]
        assert [j["waiting"] for j in listed] == [job["waiting"]]

        page = browser.new_page()
        try:
            page.goto(f"{server.url}/?job={job_id}")
            banner = page.locator("#server-banner")
            banner.wait_for(state="visible")
            assert "The server's disk is full" in banner.inner_text()
            assert "--min_free_mb" in banner.inner_text()
            waiting = page.locator("#detail-waiting")
            waiting.wait_for(state="visible")
            assert waiting.inner_text().startswith("Waiting for disk space: no space left")
            page.screenshot(path="/tmp/disk_full.png")
        finally:
            page.close()


def test_a_server_that_cannot_write_its_store_starts_read_only_and_takes_work_later(tmp_path):
    runs_dir = tmp_path / "runs"
    runs_dir.mkdir()
    with Store(runs_dir / "dexdash.sqlite") as store:
        done = add_job(store, "expert", 1, horizon=20)
        store.claim_next_episode("old-server")  # left running by a server that died
    with faults.injected("store", under=runs_dir):
        server = start_server(_settings(runs_dir))
        try:
            with server.client() as client:
                health = client.get("/api/health").json()
                assert health["status"] == "read_only" and health["workers"] == []
                assert "the server is read-only" in health["read_only"]
                assert client.get(f"/api/jobs/{done}").json()["progress"]["running"] == 1
                assert client.get("/").status_code == 200  # the page
                refused = client.post("/api/jobs", json=JOB)
                assert refused.status_code == 507 and "read-only" in refused.json()["detail"]
                assert client.delete(f"/api/jobs/{done}").status_code == 507
        except BaseException:
            server.stop()
            raise
    try:  # the fault is gone: space is back
        with server.client() as client:
            wait_for(
                lambda: client.get("/api/health").json()["status"] == "ok",
                30,
                "the server to take work",
            )
            health = client.get("/api/health").json()
            assert health["read_only"] is None and len(health["workers"]) == 1
            # The episode the old server left running was re-queued and runs now.
            assert wait_for_job(client, done, 60)["status"] == "completed"
            created = client.post("/api/jobs", json=JOB)
            assert created.status_code == 201, created.text
            assert wait_for_job(client, created.json()["id"], 60)["status"] == "completed"
    finally:
        server.stop()
