"""The server's edges on a real server: numbers JSON cannot carry back and request targets
sent exactly as written (no client normalises them on the way)."""

from __future__ import annotations

import socket
from urllib.parse import urlsplit

import pytest

from tests.helpers.server import TOKEN, finished_expert_job

# Python's JSON reader takes these; none is a number a response may echo (JSON has no NaN).
NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e400", "-1e400")
BODY_ROUTES = (
    "/api/jobs",
    "/api/sweeps",
    "/api/jobs/{job_id}/operator",
    "/api/jobs/{job_id}/estop",
    "/api/viewer/show",
)


def raw_get(url: str, target: str, *, token: str | None = None) -> int:
    """The status of `GET <target>` sent byte for byte as given (httpx would resolve
    `..` and `.` segments before sending)."""
    parts = urlsplit(url)
    assert parts.hostname == "127.0.0.1" and parts.port is not None
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    request = f"GET {target} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}Connection: close\r\n\r\n"
    with socket.create_connection((parts.hostname, parts.port), timeout=30) as sock:
        sock.sendall(request.encode("ascii"))
        status_line = sock.makefile("rb").readline().decode("ascii")
    return int(status_line.split()[1])


@pytest.fixture(scope="module")
def finished_job(server) -> str:
    return finished_expert_job(server)


@pytest.mark.parametrize("number", NON_FINITE)
@pytest.mark.parametrize("field", ["n_rollouts", "horizon", "fps", "seed"])
def test_a_non_finite_number_in_a_job_body_is_a_422(server, finished_job, field, number):
    body = f'{{"agent": "expert", "env": "lift_box", "n_rollouts": 1, "{field}": {number}}}'
    for token, expected in ((TOKEN, 422), (None, 401)):  # writes need the token first
        with server.client(token=token) as client:
            response = client.post(
                "/api/jobs", content=body, headers={"Content-Type": "application/json"}
            )
        assert response.status_code == expected, response.text
        if expected == 422:
            assert field in response.text


@pytest.mark.parametrize("route", BODY_ROUTES)
def test_every_route_with_a_body_refuses_non_finite_numbers_without_a_5xx(
    server, finished_job, route
):
    path = route.format(job_id=finished_job)
    for number in NON_FINITE:
        body = f'{{"agent": "expert", "env": "lift_box", "n_rollouts": {number}, "x": {number}}}'
        for token in (TOKEN, None):
            with server.client(token=token) as client:
                response = client.post(
                    path, content=body, headers={"Content-Type": "application/json"}
                )
            assert response.status_code < 500, (path, number, response.text)


@pytest.mark.parametrize(
    "name",
    [
        "errors/episode_0000.txt",
        "%2e/errors/episode_0000.txt",
        ".%2ferrors/episode_0000.txt",
        "./errors/episode_0000.txt",
        "episodes/../errors/episode_0000.txt",
        "videos/%2e%2e/errors/episode_0000.txt",
        "errors/./episode_0000.txt",
    ],
)
def test_tracebacks_need_the_token_however_their_name_is_spelt(server, finished_job, name):
    error_file = server.settings.runs_dir / finished_job / "errors" / "episode_0000.txt"
    error_file.parent.mkdir(exist_ok=True)
    error_file.write_text("Traceback (most recent call last): a secret path\n")
    target = f"/api/jobs/{finished_job}/artifacts/{name}"
    assert raw_get(server.url, target) == 401
    assert raw_get(server.url, target, token=TOKEN) == 200


def test_a_link_into_the_errors_folder_needs_the_token(server, finished_job):
    job_dir = server.settings.runs_dir / finished_job
    (job_dir / "errors").mkdir(exist_ok=True)
    (job_dir / "errors" / "episode_0000.txt").write_text("Traceback: a secret path\n")
    link = job_dir / "all_errors"
    if not link.exists():
        link.symlink_to(job_dir / "errors", target_is_directory=True)
    target = f"/api/jobs/{finished_job}/artifacts/all_errors/episode_0000.txt"
    assert raw_get(server.url, target) == 401
    assert raw_get(server.url, target, token=TOKEN) == 200
