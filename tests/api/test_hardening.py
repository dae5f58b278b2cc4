"""A server reads, fetches and connects only where its operator allowed, and one slow
submission does not hold up the others (a real server on loopback)."""

from __future__ import annotations

import select
import socket
import threading
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from dexdash.api import Settings
from dexdash.api.access import ServerAccess
from dexdash.policy.agents.download import hf_headers
from tests.helpers.hub import Answer, LoopbackHub
from tests.helpers.policies import claim_member_size, write_bc_checkpoint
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


@pytest.fixture
def hub(monkeypatch, tmp_path) -> Iterator[LoopbackHub]:
    """A Hub on 127.0.0.1 (the one host the strict server fetches from) as $HF_ENDPOINT,
    the download cache in the test's folder."""
    monkeypatch.setenv("DEXDASH_CACHE", str(tmp_path / "cache"))
    with LoopbackHub("127.0.0.1") as running:
        monkeypatch.setenv("HF_ENDPOINT", running.url)
        yield running


def test_hf_downloads_keep_the_url_rules(api, hub, tmp_path):
    """An `hf://` file is fetched as its Hub URL with the server's own checks: a redirect to
    an address it does not fetch from (::1) is refused before connecting there; one to an
    allowed host is followed, and the file is checked before it is cached."""
    good = write_bc_checkpoint(tmp_path / "bc.pth").read_bytes()
    with LoopbackHub("::1") as elsewhere:
        elsewhere.routes["/bc.pth"] = Answer(body=good)
        hub.routes["/owner/repo/resolve/main/away.pth"] = Answer(
            302, {"Location": f"{elsewhere.url}/bc.pth"}
        )
        hub.routes["/owner/repo/resolve/v1/bc.pth"] = Answer(
            302, {"Location": f"{hub.url}/cdn/bc.pth"}
        )
        hub.routes["/cdn/bc.pth"] = Answer(body=good)
        with no_new_jobs(api):
            response = api.post("/api/jobs", json=_job("hf://owner/repo/away.pth"))
        assert response.status_code == 403, response.text
        assert "(a redirect)" in response.json()["detail"]
        assert elsewhere.requests == []  # never connected
    response = api.post("/api/jobs", json=_job("hf://owner/repo@v1/bc.pth"))
    assert response.status_code == 201, response.text
    api.delete(f"/api/jobs/{response.json()['id']}")
    assert hub.paths()[-2:] == ["/owner/repo/resolve/v1/bc.pth", "/cdn/bc.pth"]
    cached = list((tmp_path / "cache" / "downloads").iterdir())
    assert [p.read_bytes() for p in cached] == [good]


def test_a_downloaded_zip_bomb_is_refused_unread_and_not_cached(api, hub, tmp_path):
    bomb = claim_member_size(write_bc_checkpoint(tmp_path / "bomb.pth"), "/data/0", 4 * 10**9)
    hub.routes["/bomb.pth"] = Answer(body=bomb.read_bytes())
    hub.routes["/owner/repo/resolve/main/bomb.pth"] = Answer(body=bomb.read_bytes())
    with no_new_jobs(api):
        for agent in (f"{hub.url}/bomb.pth", "hf://owner/repo/bomb.pth"):
            response = api.post("/api/jobs", json=_job(agent))
            assert response.status_code == 422, response.text
            assert "refused unread" in response.json()["detail"]
    assert list((tmp_path / "cache" / "downloads").iterdir()) == []


def test_a_token_is_not_sent_on_to_another_host(monkeypatch, tmp_path):
    """The Hub's token goes to the Hub's host, never with a redirect to another."""
    monkeypatch.setenv("HF_TOKEN", "hub-secret")
    access = ServerAccess.build(runs_dir=tmp_path, allow_agent_urls=("127.0.0.1", "::1"))
    with LoopbackHub("127.0.0.1") as first, LoopbackHub("::1") as second:
        second.routes["/file"] = Answer(body=b"the file")
        first.routes["/start"] = Answer(302, {"Location": f"{second.url}/file"})
        with access.opener().open(
            urllib.request.Request(f"{first.url}/start", headers=hf_headers()), timeout=10
        ) as response:
            assert response.read() == b"the file"
    assert first.requests[0][1]["Authorization"] == "Bearer hub-secret"
    assert "Authorization" not in second.requests[0][1]
