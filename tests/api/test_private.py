"""A private server (`--private`) on a real uvicorn: every request under /api needs the
token, the event stream and files included; the page's cookie vouches for reads only; the
live viewer listens on loopback alone."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import psutil
import pytest

from dexdash.api import Settings, create_app
from dexdash.api.deps import TOKEN_COOKIE
from dexdash.errors import DexdashError
from tests.helpers.server import (
    TOKEN,
    RunningServer,
    finished_expert_job,
    private_settings,
    start_server,
)


@pytest.fixture(scope="module")
def private(tmp_path_factory) -> Iterator[RunningServer]:
    # What the server would listen on, 0.0.0.0: the viewer still keeps to loopback.
    settings = private_settings(tmp_path_factory.mktemp("private-runs"), host="0.0.0.0")
    running = start_server(settings)
    yield running
    running.stop()


@pytest.fixture(scope="module")
def finished_job(private) -> str:
    return finished_expert_job(private)


def _get_paths(client: httpx.Client, job_id: str) -> list[str]:
    """Every GET route of the schema (the event stream apart), its parameters filled in."""
    openapi = client.get("/openapi.json").json()
    paths = []
    for path, operations in openapi["paths"].items():
        if "get" in operations and path != "/api/events":
            paths.append(
                path.replace("{job_id}", job_id)
                .replace("{sweep_id}", "nosweep")
                .replace("{task}", "lift_box")
                .replace("{index}", "0")
                .replace("{episode_index}", "0")
                .replace("{name}", "stats.json")
            )
    return paths


def test_every_route_needs_the_token(private, finished_job):
    with private.client(token=None) as stranger, private.client() as holder:
        paths = _get_paths(holder, finished_job)
        assert len(paths) > 10 and "/api/health" in paths
        for path in paths:
            refused = stranger.get(path)
            assert refused.status_code == 401, (path, refused.text)
            assert "private" in refused.json()["detail"]
            assert holder.get(path).status_code != 401, path
        wrong = stranger.get("/api/health", headers={"Authorization": "Bearer wrong"})
        assert wrong.status_code == 401
        assert stranger.post("/api/jobs", json={"agent": "expert"}).status_code == 401
        # The page itself loads (it holds no data), so that it can ask for the token.
        assert stranger.get("/").status_code == 200
        assert stranger.get(f"/operator/{finished_job}").status_code == 200


def test_the_event_stream_needs_the_token_and_takes_the_pages_cookie(private):
    with httpx.stream("GET", f"{private.url}/api/events", timeout=10) as response:
        assert response.status_code == 401
    cookies = {TOKEN_COOKIE: TOKEN}
    with httpx.stream("GET", f"{private.url}/api/events", cookies=cookies, timeout=10) as response:
        assert response.status_code == 200
        first = [line for line, _ in zip(response.iter_lines(), range(5), strict=False)]
        assert any(line.startswith(": connected") for line in first), first


def test_the_cookie_vouches_for_reads_only(private, finished_job):
    with httpx.Client(base_url=private.url, cookies={TOKEN_COOKIE: TOKEN}, timeout=30) as page:
        assert page.get(f"/api/jobs/{finished_job}").status_code == 200
        assert page.get(f"/api/jobs/{finished_job}/artifacts/stats.json").status_code == 200
        # A change needs the header: another site's form could send the cookie.
        assert page.delete(f"/api/jobs/{finished_job}").status_code == 401


def test_the_live_viewer_listens_on_loopback_only(private):
    with private.client() as client:
        viewer = client.get("/api/viewer").json()
    assert viewer["enabled"] and viewer["loopback_only"]
    listening = [
        c.laddr.ip
        for c in psutil.Process().net_connections(kind="tcp")
        if c.status == psutil.CONN_LISTEN and c.laddr.port == viewer["port"]
    ]
    assert listening and all(ip == "127.0.0.1" for ip in listening), listening


def test_private_needs_a_token(tmp_path):
    with pytest.raises(DexdashError, match=r"--private .* set DEXDASH_TOKEN"):
        create_app(Settings(runs_dir=tmp_path, private=True, viewer=False))
