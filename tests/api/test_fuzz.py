"""Fuzzing the API from its own OpenAPI schema (schemathesis) against a real server on
loopback, with the token and without it: no input may get a 5xx.

Every operation but the event stream (which never ends) gets generated requests, valid and
invalid by the schema; a 5xx answer or a broken connection fails the test. The server is one
of its own, with small bounds, so that a generated job that is valid runs briefly.
"""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from dexdash.api import Settings
from tests.conftest import cancel_active_jobs
from tests.helpers.server import TOKEN, RunningServer, start_server

EXAMPLES = 100  # per operation, each sent with and without the token


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory) -> Iterator[RunningServer]:
    settings_ = Settings(
        runs_dir=tmp_path_factory.mktemp("fuzz-runs"),
        workers=1,
        token=TOKEN,
        viewer=False,
        shutdown_grace_s=0.0,
        max_episodes_per_job=2,
        max_horizon=20,
        max_camera_size=64,
        resolve_timeout_s=2.0,
    )
    running = start_server(settings_)
    yield running
    with running.client() as client:
        cancel_active_jobs(client)
    running.stop()


@pytest.fixture(scope="module")
def api_schema(fuzzed):
    return schemathesis.openapi.from_url(f"{fuzzed.url}/openapi.json")


# The event stream never ends (heartbeats keep it open): not a request/response operation.
schema = schemathesis.pytest.from_fixture("api_schema").exclude(path="/api/events")


@schema.parametrize()
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    derandomize=True,  # the same cases every run: a failure reproduces
)
def test_no_input_gets_a_server_error(case, fuzzed):
    for headers in ({"Authorization": f"Bearer {TOKEN}"}, {}):  # with the token, without
        case.call_and_validate(
            base_url=fuzzed.url, headers=headers, checks=[not_a_server_error], timeout=30
        )


def test_the_fuzzed_server_is_still_healthy(fuzzed):
    with httpx.Client(base_url=fuzzed.url, timeout=10) as client:
        assert client.get("/api/health").json()["status"] == "ok"


# Python's JSON reader takes these (JSON itself has no such numbers): a server that echoes
# them back in its 422 must spell them, not fail on them.
NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e400", "-1e400")


def _json_bodies(openapi: dict) -> Iterator[tuple[str, str, list[str]]]:
    """(method, path, property names) of every operation that takes a JSON object."""
    for path, operations in openapi["paths"].items():
        for method, operation in operations.items():
            content = operation.get("requestBody", {}).get("content", {})
            if "application/json" not in content:
                continue
            body_schema = content["application/json"]["schema"]
            if "$ref" in body_schema:
                body_schema = openapi["components"]["schemas"][body_schema["$ref"].split("/")[-1]]
            yield method, path, sorted(body_schema.get("properties", {}))


def test_non_finite_numbers_in_any_field_get_no_server_error(fuzzed):
    with httpx.Client(base_url=fuzzed.url, timeout=30) as client:
        openapi = client.get("/openapi.json").json()
        bodies = list(_json_bodies(openapi))
        assert len(bodies) >= 4
        for method, path, names in bodies:
            url = path.replace("{job_id}", "0" * 12)
            for name in names:
                for number in NON_FINITE:
                    body = f'{{"agent": "expert", "env": "lift_box", "{name}": {number}}}'
                    for headers in ({"Authorization": f"Bearer {TOKEN}"}, {}):
                        response = client.request(
                            method, url, content=body,
                            headers={**headers, "Content-Type": "application/json"},
                        )  # fmt: skip
                        assert response.status_code < 500, (method, path, name, response.text)
