"""A server reads, fetches and connects only where its operator allowed, and one slow
submission does not hold up the others (a real server on loopback)."""

from __future__ import annotations

import select
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from dexdash.api import Settings
from tests.helpers.policies import write_bc_checkpoint
from tests.helpers.server import RunningServer, no_new_jobs, start_server

RESOLVE_TIMEOUT_S = 5.0


@pytest.fixture(scope="module")
def allowed_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("allowed")


@pytest.fixture(scope="module")
def silent() -> Iterator[socket.socket]:
    """A TCP port that accepts connections (the kernel's backlog) and never answers."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen(128)
        yield sock


@pytest.fixture(scope="module")
def strict(tmp_path_factory, allowed_dir, silent) -> Iterator[RunningServer]:
    """A server that allows one checkpoint directory and fetches only from 127.0.0.2 (where
    nothing listens) and from the silent port's host, 127.0.0.1, when asked explicitly."""
    settings = Settings(
        runs_dir=tmp_path_factory.mktemp("strict-runs"),
        workers=1,
        viewer=False,
        shutdown_grace_s=0.0,
        checkpoint_dirs=(allowed_dir,),
        allow_agent_urls=("127.0.0.1",),
        resolve_threads=2,
        resolve_timeout_s=RESOLVE_TIMEOUT_S,
    )
    running = start_server(settings)
    yield running
    running.stop()


@pytest.fixture
def api(strict) -> Iterator[httpx.Client]:
    with strict.client(token=None) as client:
        yield client


def _job(agent: str, **extra) -> dict:
    return {"agent": agent, "env": "lift_box", "n_rollouts": 1, "horizon": 5, "seed": 0, **extra}


def _no_connection(sock: socket.socket) -> bool:
    readable, _, _ = select.select([sock], [], [], 0.2)
    return not readable


def test_server_paths_outside_the_allowed_directories_are_refused_alike(api, allowed_dir, tmp_path):
    write_bc_checkpoint(allowed_dir / "bc.pth")
    assert api.post("/api/jobs", json=_job(str(allowed_dir / "bc.pth"))).status_code == 201
    secret = tmp_path / "secret.pth"
    write_bc_checkpoint(secret)
    (allowed_dir / "escape.pth").symlink_to(secret)
    details = set()
    with no_new_jobs(api):
        for agent in (str(secret), str(tmp_path / "missing.pth"), str(allowed_dir / "escape.pth"),
                      f"replay:{tmp_path}/demos.hdf5", "/etc/hostname"):  # fmt: skip
            response = api.post("/api/jobs", json=_job(agent))
            assert response.status_code == 403, response.text
            assert response.json()["error"] == "AccessRefused"
            path = agent.removeprefix("replay:")
            details.add(response.json()["detail"].replace(repr(path), "PATH"))
    assert len(details) == 1 and "--checkpoint_dirs" in details.pop()


def test_urls_are_fetched_only_from_allowed_hosts_and_never_probed(api, silent):
    with no_new_jobs(api):
        for url in ("http://127.0.0.2:9/m.pth", "http://localhost:1/m.pth",
                    "http://169.254.169.254/latest/meta-data",
                    "hf://owner/repo/m.pth"):  # fmt: skip
            response = api.post("/api/jobs", json=_job(url))
            assert response.status_code == 403, response.text
            assert "--allow_agent_urls" in response.json()["detail"]


def test_robot_agents_must_be_listed(api, silent):
    port = silent.getsockname()[1]
    with no_new_jobs(api):
        for change in (
            {"robot": f"127.0.0.1:{port}"},
            {"env_kwargs": {"robot": f"127.0.0.1:{port}"}},
        ):
            response = api.post("/api/jobs", json=_job("expert", **change))
            assert response.status_code == 403, response.text
            assert "--robot_agents" in response.json()["detail"]
    assert _no_connection(silent)  # the server never connected there


def test_a_download_that_never_answers_holds_up_nothing_else(api, silent):
    port = silent.getsockname()[1]
    n = 12  # more than the resolver's threads: the rest wait in its queue
    results: list[httpx.Response] = []

    def submit(i: int) -> None:
        with httpx.Client(base_url=str(api.base_url), timeout=60) as client:
            results.append(client.post("/api/jobs", json=_job(f"http://127.0.0.1:{port}/{i}.pth")))

    threads = [threading.Thread(target=submit, args=(i,)) for i in range(n)]
    for thread in threads:
        thread.start()
    health = [api.get("/api/health") for _ in range(5)]
    jobs = api.get("/api/jobs")
    pending = n - len(results)  # read after the other requests were answered
    for thread in threads:
        thread.join(60)
    assert all(r.status_code == 200 for r in health) and jobs.status_code == 200
    assert pending == n  # every submission was still waiting on its download meanwhile
    assert len(results) == n
    for response in results:  # out of time waiting (504), or the read itself timed out (422)
        detail = response.json()["detail"]
        assert (response.status_code, "did not finish within 5 s" in detail) == (504, True) or (
            response.status_code == 422 and "timed out" in detail
        ), response.text
    assert any(r.status_code == 504 for r in results)  # the queued ones never ran
