"""A client of a `dexdash serve` server: `dexdash eval --server URL` and `dexdash label`.

`ServerClient` wraps the JSON API (a refused request raises `RemoteError` carrying the
server's message). `eval_on_server` is `dexdash eval` run by a server: a local checkpoint
file is uploaded first, the job is submitted and followed over `GET /api/events` with the
same progress bar, and the outputs asked for (`--json_path`, `--dataset_path`,
`--video_path`, `--per_episode_video`, `--error_path`) are written from the job's
artifacts, in the formats `dexdash eval` writes them.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.closing import Closing
from dexdash.errors import DexdashError

__all__ = [
    "RemoteError",
    "ServerClient",
    "eval_on_server",
    "label_on_server",
    "sweep_on_server",
]

TOKEN_ENV = "DEXDASH_TOKEN"
FINAL_STATUSES = ("completed", "failed", "cancelled")
# The SSE stream sends a heartbeat every 15 s by default: silence for longer means trouble.
_READ_TIMEOUT_S = 60.0
_RECONNECTS = 5


class RemoteError(DexdashError):
    """The server refused a request, or could not be reached."""

    def __init__(self, message: str, status_code: int | None = None, body: Any = None) -> None:
        self.status_code = status_code
        self.body = body
        super().__init__(message)


class ServerClient(Closing):
    """The JSON API of the server at `url`; `token` (default: `$DEXDASH_TOKEN`) goes with
    every request."""

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 60.0) -> None:
        import httpx

        self.url = url.rstrip("/")
        if not self.url.startswith(("http://", "https://")):
            raise RemoteError(f"--server {url!r}: give the server's URL, e.g. http://HOST:8000")
        token = os.environ.get(TOKEN_ENV) if token is None else token
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s)

    def close(self) -> None:
        self._http.close()

    def request(self, method: str, path: str, **kwargs: Any) -> Any:
        """One API call; the decoded JSON reply. A 4xx/5xx raises `RemoteError` with the
        server's `detail`."""
        return self._send(method, path, **kwargs).json()

    def get_text(self, path: str) -> str:
        """A GET whose reply is text (a report page, a CSV table); errors as `request`."""
        return self._send("GET", path).text

    def _send(self, method: str, path: str, **kwargs: Any) -> Any:
        import httpx

        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise RemoteError(f"cannot reach the server at {self.url}: {exc}") from None
        if response.status_code >= 400:
            try:
                body = response.json()
            except ValueError:
                body = response.text
            detail = body.get("detail", body) if isinstance(body, dict) else body
            if isinstance(detail, list):  # FastAPI's request validation errors
                detail = "; ".join(
                    f"{'.'.join(str(p) for p in d.get('loc', []))}: {d.get('msg')}" for d in detail
                )
            raise RemoteError(
                f"the server refused {method} {path} ({response.status_code}): {detail}",
                response.status_code,
                body,
            )
        return response

    def upload_checkpoint(self, path: Path) -> dict[str, Any]:
        with open(path, "rb") as f:
            return self.request(
                "POST",
                "/api/checkpoints",
                params={"name": path.name},
                content=f,
                headers={"Content-Type": "application/octet-stream"},
            )

    def download(self, job_id: str, name: str, dest: Path) -> Path:
        """Save the job's artifact `name` to `dest` (whole, or not at all)."""
        return self.download_path(
            f"/api/jobs/{job_id}/artifacts/{name}", dest, what=f"{name} of job {job_id}"
        )

    def download_path(
        self, path: str, dest: Path, *, params: dict[str, str] | None = None, what: str = ""
    ) -> Path:
        """Save the reply to GET `path` to `dest` (whole, or not at all)."""
        import httpx

        what = what or path
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.name}.part")
        try:
            with self._http.stream("GET", path, params=params) as response:
                if response.status_code >= 400:
                    response.read()
                    raise RemoteError(
                        f"cannot download {what} ({response.status_code}): {response.text}",
                        response.status_code,
                    )
                with open(tmp, "wb") as f:
                    for chunk in response.iter_bytes():
                        f.write(chunk)
        except httpx.HTTPError as exc:
            raise RemoteError(f"cannot download {what}: {exc}") from None
        os.replace(tmp, dest)
        return dest

    def events(self) -> Iterator[tuple[str, dict[str, Any] | None]]:
        """`GET /api/events` as (type, data); ("connected", None) once the stream is open."""
        import httpx

        timeout = httpx.Timeout(self._http.timeout.connect, read=_READ_TIMEOUT_S)
        with self._http.stream("GET", "/api/events", timeout=timeout) as response:
            if response.status_code >= 400:
                raise RemoteError(f"GET /api/events: {response.status_code}")
            kind, data = None, []
            for line in response.iter_lines():
                if line.startswith(": connected"):
                    yield "connected", None
                elif line.startswith("event: "):
                    kind = line[len("event: ") :]
                elif line.startswith("data: "):
                    data.append(line[len("data: ") :])
                elif line == "" and kind is not None:
                    yield kind, json.loads("\n".join(data))
                    kind, data = None, []

    def follow(self, job_id: str, on_job: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
        """Call `on_job(job)` whenever the job changes, until it ends; the final job. The
        event stream is re-opened (and the job re-read) if it drops."""
        import httpx

        failures = 0
        while True:
            try:
                for kind, data in self.events():
                    if kind == "connected":  # caught up: nothing before this is missed
                        job = self.request("GET", f"/api/jobs/{job_id}")
                        on_job(job)
                        if job["status"] in FINAL_STATUSES:
                            return job
                    elif kind == "job" and data is not None and data["id"] == job_id:
                        on_job(data)
                        if data["status"] in FINAL_STATUSES:
                            return self.request("GET", f"/api/jobs/{job_id}")
                    failures = 0
            except (httpx.HTTPError, RemoteError) as exc:
                failures += 1
                if failures > _RECONNECTS:
                    raise RemoteError(f"lost the server's event stream: {exc}") from None
                time.sleep(min(2.0**failures, 10.0))


# --- dexdash eval --server ------------------------------------------------------------------

# `dexdash eval` flags a server job cannot take, and what to do instead.
_NOT_WITH_SERVER = {
    "render": "--render is for a local run; the server's jobs are watched from its dashboard",
    "hz": "--hz measures this machine's action rate; run it without --server",
    "trust_checkpoint": "--trust_checkpoint is never sent to a server: it loads checkpoints "
    "only with the safe loader",
    "operator_answers": "--operator_answers is for a local run; answer a server's real-robot "
    "prompts in its dashboard or with `dexdash label`",
    "log_to": "--log_to is for a local run: a server logs its jobs to the trackers `dexdash "
    "serve --log_to` names",
}


@dataclass(frozen=True)
class RemoteResult:
    """A job run by the server: the job as it ended and the averaged stats (per-episode
    rows under "episodes"), as `dexdash eval` prints and writes them."""

    job: dict[str, Any]
    stats: dict[str, Any] | None


def _agent_for_server(client: ServerClient, agent: str, log: Callable[[str], None]) -> str:
    """A checkpoint file on this machine is uploaded; names, URLs and `upload:` ids pass."""
    from dexdash.policy.agents.ref import AgentRef

    ref = AgentRef.parse(agent)
    if ref.kind == "replay":
        raise RemoteError(
            "--agent replay:... names a dataset on the server's disk; with --server give a "
            "checkpoint (a local file is uploaded), 'demo' or 'expert'"
        )
    path = None if ref.local_path is None else ref.local_path.expanduser()
    if path is not None and path.is_file():
        record = client.upload_checkpoint(path)
        log(f"dexdash: uploaded {path} as {record['agent']}")
        return record["agent"]
    return agent


@dataclass(frozen=True)
class _Outputs:
    """The output files `dexdash eval` was asked for (None: not asked)."""

    json_path: Path | None
    dataset_path: Path | None
    video_path: Path | None
    per_episode_video: Path | None
    error_path: Path | None
    fps: float

    @classmethod
    def of(cls, flags: Mapping[str, Any]) -> _Outputs:
        def path(name: str) -> Path | None:
            return None if flags.get(name) in (None, "") else Path(flags[name])

        return cls(
            json_path=path("json_path"),
            dataset_path=path("dataset_path"),
            video_path=path("video_path"),
            per_episode_video=path("per_episode_video"),
            error_path=path("error_path"),
            fps=float(flags.get("fps") or 20.0),
        )


def _write_outputs(client: ServerClient, job: dict[str, Any], spec: _Outputs) -> None:
    """The files of `dexdash eval`, from the job's artifacts (finished episodes only)."""
    job_id = job["id"]
    episodes = client.request("GET", f"/api/jobs/{job_id}/episodes")["data"]
    done = [e for e in episodes if e["status"] == "completed"]
    if spec.json_path and done:
        client.download(job_id, "stats.json", spec.json_path)
    if spec.per_episode_video:
        for e in done:
            if "video" in e["artifacts"]:
                dest = spec.per_episode_video / Path(e["artifacts"]["video"]).name
                client.download(job_id, e["artifacts"]["video"], dest)
    if not (spec.dataset_path or spec.video_path) or not done:
        return
    with tempfile.TemporaryDirectory(prefix="dexdash-remote-") as tmp:
        if spec.dataset_path:
            files = [
                client.download(job_id, e["artifacts"]["hdf5"], Path(tmp) / f"{e['index']}.hdf5")
                for e in done
            ]
            _combine_datasets(files, [e["index"] for e in done], spec.dataset_path)
        if spec.video_path:
            videos = [
                client.download(job_id, e["artifacts"]["video"], Path(tmp) / f"{e['index']}.mp4")
                for e in done
                if "video" in e["artifacts"]
            ]
            _concat_videos(videos, spec.video_path, fps=spec.fps)


def _combine_datasets(files: list[Path], indices: list[int], dest: Path) -> None:
    """One robomimic file (`demo_i` for episode i, in index order) from per-episode files."""
    from dexdash.io.hdf5 import DatasetReader, DatasetWriter, read_env_args

    with DatasetWriter(dest, env_args=read_env_args(files[0]), overwrite=True) as writer:
        for path, index in sorted(zip(files, indices, strict=True), key=lambda p: p[1]):
            with DatasetReader(path) as reader:
                writer.write_episode(index, reader.episode(index))


def _concat_videos(videos: list[Path], dest: Path, *, fps: float) -> None:
    import imageio.v2 as imageio

    from dexdash.io.video import VideoWriter

    with VideoWriter(dest, fps=fps) as writer:
        for path in videos:
            with imageio.get_reader(str(path), format="FFMPEG") as reader:
                # imageio's readers iterate over their frames (untyped there)
                for frame in reader:  # type: ignore[attr-defined]
                    writer.append(frame)


def eval_on_server(
    flags: Mapping[str, Any],
    *,
    server: str,
    token: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> RemoteResult:
    """Run `dexdash eval` with `flags` (values by flag name) as a job of the server at
    `server`; the server checks the flags, and the files asked for are written here."""
    for flag, why in _NOT_WITH_SERVER.items():
        if flags.get(flag):
            raise RemoteError(why)
    from tqdm import tqdm

    from dexdash.api.schemas import JobCreate

    spec = _Outputs.of(flags)
    agent_text = str(flags["agent"])
    with ServerClient(server, token=token) as client:
        agent = _agent_for_server(client, agent_text, log)
        job = client.request("POST", "/api/jobs", json=JobCreate.body_of(flags, agent=agent))
        job_id = job["id"]
        log(f"dexdash: job {job_id} on {client.url} (seed {job['spec']['seed']})")
        bar = tqdm(
            total=job["n_episodes"],
            desc=f"eval {Path(agent_text).name}",
            unit="episode",
            disable=not progress,
            dynamic_ncols=True,
        )
        asked: set[str] = set()

        def on_job(data: dict[str, Any]) -> None:
            bar.update(data["progress"]["finished"] - bar.n)
            if data["status"] == "awaiting_operator" and job_id not in asked:
                asked.add(job_id)
                log(
                    f"dexdash: job {job_id} waits for its operator: answer in the dashboard "
                    f"({client.url}) or with `dexdash label --server {client.url} {job_id} "
                    "yes|no`"
                )

        try:
            job = client.follow(job_id, on_job)
        except KeyboardInterrupt:
            bar.close()
            log(
                f"dexdash: stopped following; job {job_id} goes on on the server (cancel it "
                f"with DELETE {client.url}/api/jobs/{job_id})"
            )
            raise
        bar.close()
        try:
            _write_outputs(client, job, spec)
        except Exception:
            if spec.error_path:
                spec.error_path.write_text(traceback.format_exc())
            raise
        stats = None
        if job["progress"]["completed"]:
            stats = client.request("GET", f"/api/jobs/{job_id}")["stats"]
    if job["status"] != "completed":
        message = f"job {job_id} {job['status']}: {job['error'] or '(no reason given)'}"
        if spec.error_path:
            spec.error_path.write_text(message + "\n")
        raise RemoteError(message)
    return RemoteResult(job=job, stats=stats)


def sweep_on_server(
    flags: Mapping[str, Any],
    agents: list[str],
    *,
    server: str,
    token: str | None = None,
    poll_s: float = 1.0,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run a sweep of `agents` with `flags` on the server (`POST /api/sweeps`: local
    checkpoint files are uploaded first) and wait for it; returns `GET /api/sweeps/{id}`."""
    from dexdash.api.schemas import JobCreate
    from dexdash.rollout.sweep import PER_RUN_FILES

    for flag, why in _NOT_WITH_SERVER.items():
        if flags.get(flag):
            raise RemoteError(why)
    given = [name for name in PER_RUN_FILES if flags.get(name)]
    if given:
        raise RemoteError(
            f"--{given[0]} with several agents: each agent's run would write over it; fetch "
            "each job's files from the server (GET /api/jobs/{id}/artifacts)"
        )
    with ServerClient(server, token=token) as client:
        names = [_agent_for_server(client, agent, log) for agent in agents]
        body = {k: v for k, v in JobCreate.body_of(flags, agent="").items() if k != "agent"}
        sweep = client.request("POST", "/api/sweeps", json={**body, "agents": names})
        log(f"dexdash: sweep {sweep['id']} on {client.url} (seed {sweep['seed']}): jobs "
            f"{', '.join(sweep['job_ids'])}")  # fmt: skip
        done = -1
        while sweep["status"] in ("queued", "running"):
            finished = sum(p["status"] in FINAL_STATUSES for p in sweep["points"])
            if finished != done:
                log(f"dexdash: sweep {sweep['id']}: {finished} of {len(names)} agents done")
                done = finished
            time.sleep(poll_s)
            sweep = client.request("GET", f"/api/sweeps/{sweep['id']}")
    if sweep["status"] != "completed":
        raise RemoteError(f"sweep {sweep['id']} {sweep['status']}: see its jobs on {server}")
    return sweep


def label_on_server(
    url: str,
    job_id: str,
    answer: str,
    *,
    episode: int | None = None,
    by: str | None = None,
    token: str | None = None,
) -> dict[str, Any]:
    """Answer the job's pending success prompt (`yes`/`no`), or with `episode` correct a
    finished episode's label. Returns the server's reply."""
    answers = {"yes": True, "y": True, "no": False, "n": False}
    if answer.lower() not in answers:
        raise RemoteError(f"the answer must be yes or no (y/n); got {answer!r}")
    body: dict[str, Any] = {"action": "label", "success": answers[answer.lower()]}
    if episode is not None:
        body["episode"] = episode
    body["by"] = by or f"cli:{os.environ.get('USER', 'unknown')}"
    with ServerClient(url, token=token) as client:
        return client.request("POST", f"/api/jobs/{job_id}/operator", json=body)
