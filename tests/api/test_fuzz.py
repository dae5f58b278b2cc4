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
