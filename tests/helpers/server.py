"""Real dexdash servers: uvicorn in a thread of the test process (the suite's shared one), or
`dexdash serve` as a process of its own; an SSE reader; job waits."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import uvicorn

from dexdash.api import Settings, create_app
from tests.helpers.waiting import wait_for

TOKEN = "s3cret-token"


@dataclass
class RunningServer:
    url: str
    settings: Settings
    server: uvicorn.Server
    thread: threading.Thread

    def client(self, token: str | None = TOKEN) -> httpx.Client:
        headers = {} if token is None else {"Authorization": f"Bearer {token}"}
        return httpx.Client(base_url=self.url, headers=headers, timeout=30.0)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=60)
        assert not self.thread.is_alive(), "the server did not shut down"


def shared_settings(runs_dir: Path) -> Settings:
    """The settings of the suite's shared servers: the token, two workers, fast events, the
    viewer on a free port, no grace at shutdown; the tests' files (under the temp dir) and
    robot agents on loopback are allowed; the free-space guard at 1 MB (a test machine's
    disk may have less than the 500 MB default free; tests of the guard set their own)."""
    return Settings(
        runs_dir=runs_dir,
        checkpoint_dirs=(Path(tempfile.gettempdir()),),
        robot_agents=("127.0.0.1:*",),
        workers=2,
        token=TOKEN,
        shutdown_grace_s=0.0,
        events_poll_s=0.05,
        events_heartbeat_s=0.5,
        viser_port=0,
        min_free_mb=1.0,
    )


def private_settings(runs_dir: Path, **changes: Any) -> Settings:
    """`shared_settings` of a private server (`--private`: every read needs the token) with
    one worker, and `changes`."""
    return shared_settings(runs_dir).model_copy(update={"private": True, "workers": 1, **changes})


def finished_expert_job(server: RunningServer, horizon: int = 3) -> str:
    """The id of a one-episode expert job run to its end on `server` (with the token)."""
    with server.client() as client:
        body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": horizon}
        job_id = client.post("/api/jobs", json=body).json()["id"]
        wait_for_job(client, job_id, timeout_s=120)
    return job_id


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def serve_process(
    runs_dir: Path, *args: str, workers: int = 2, env: dict[str, str] | None = None
) -> Iterator[tuple[subprocess.Popen, httpx.Client]]:
    """`python -m dexdash serve` on a free loopback port with `workers` (and `args`), until
    healthy; killed at the end. `env` replaces the process environment. The tests' files
    (under the temp dir) are allowed as agents unless `args` say otherwise."""
    port = free_port()
    env = {**os.environ, "MUJOCO_GL": "egl"} if env is None else dict(env)
    env.pop("DEXDASH_TOKEN", None)
    process = subprocess.Popen(
        [sys.executable, "-m", "dexdash", "serve", "--port", str(port), "--workers", str(workers),
         "--runs_dir", str(runs_dir), *args,
         *([] if "--checkpoint_dirs" in args else ["--checkpoint_dirs", tempfile.gettempdir()]),
         *([] if "--min_free_mb" in args else ["--min_free_mb", "1"])],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30)

    def healthy() -> bool:
        if process.poll() is not None:
            raise AssertionError(f"the server exited: {process.stderr.read()}")
        with contextlib.suppress(httpx.HTTPError):
            return client.get("/api/health").status_code == 200
        return False

    try:
        wait_for(healthy, 60, "the server to start")
        yield process, client
    finally:
        client.close()
        if process.poll() is None:
            process.kill()
        process.wait(30)


def start_server(settings: Settings) -> RunningServer:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(create_app(settings), log_level="warning", timeout_graceful_shutdown=1)
    server = uvicorn.Server(config)

    def run() -> None:
        with contextlib.suppress(SystemExit):  # uvicorn exits when its startup fails
            server.run(sockets=[sock])

    thread = threading.Thread(target=run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            sock.close()
            raise RuntimeError("the server did not start (see the log above)")
        time.sleep(0.02)
    return RunningServer(f"http://127.0.0.1:{port}", settings, server, thread)


def wait_for_job(client: httpx.Client, job_id: str, timeout_s: float = 30.0) -> dict:
    def finished() -> dict | None:
        job = client.get(f"/api/jobs/{job_id}").json()
        return job if job["status"] in ("completed", "failed", "cancelled") else None

    return wait_for(finished, timeout_s, f"job {job_id} to finish")


def wait_for_group(client: httpx.Client, path: str, timeout_s: float = 240.0) -> dict:
    """A group of jobs (`/api/sweeps/{id}`, `/api/robustness/{id}`) once it is neither
    queued nor running."""

    def finished() -> dict | None:
        group = client.get(path).json()
        return None if group["status"] in ("queued", "running") else group

    return wait_for(finished, timeout_s, f"{path} to finish")


@dataclass
class EventReader:
    """Reads `GET /api/events` in a thread; `events` holds (type, data) in order."""

    url: str
    events: list[tuple[str, dict]] = field(default_factory=list)
    heartbeats: int = 0
    content_type: str = ""
    _stop: threading.Event = field(default_factory=threading.Event)
    _connected: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        assert self._connected.wait(10), "the event stream did not open"

    def _read(self) -> None:
        with httpx.stream("GET", f"{self.url}/api/events", timeout=10.0) as response:
            self.content_type = response.headers["content-type"]
            kind, data = None, []
            for line in response.iter_lines():
                if line.startswith(": connected"):
                    self._connected.set()
                elif line.startswith(": heartbeat"):
                    self.heartbeats += 1
                elif line.startswith("event: "):
                    kind = line[len("event: ") :]
                elif line.startswith("data: "):
                    data.append(line[len("data: ") :])
                elif line == "" and kind is not None:
                    self.events.append((kind, json.loads("\n".join(data))))
                    kind, data = None, []
                if self._stop.is_set():
                    return

    def of(self, kind: str, **match: Any) -> list[dict]:
        return [
            d
            for k, d in list(self.events)
            if k == kind and all(d.get(key) == v for key, v in match.items())
        ]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


@contextlib.contextmanager
def no_new_jobs(client: httpx.Client) -> Iterator[None]:
    """Asserts the store holds as many jobs after the block as before."""
    before = client.get("/api/jobs", params={"limit": 1}).json()["count"]
    yield
    assert client.get("/api/jobs", params={"limit": 1}).json()["count"] == before
