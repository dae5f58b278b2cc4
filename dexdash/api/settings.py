"""The server's settings: from arguments, else `DEXDASH_*` environment variables, else defaults.

`Settings()` reads `DEXDASH_HOST`, `DEXDASH_PORT`, `DEXDASH_WORKERS`, `DEXDASH_RUNS_DIR`,
`DEXDASH_TOKEN`, ... (the field names, upper-cased, prefixed). Keyword arguments override
them (`dexdash serve --port 9000` does `Settings(port=9000)`).
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import fields
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from dexdash.api.access import ServerAccess
from dexdash.api.limits import JobLimits
from dexdash.io.disk import DEFAULT_MIN_FREE_MB, DiskGuard

__all__ = ["STORE_FILENAME", "Settings", "default_workers"]

STORE_FILENAME = "dexdash.sqlite"


def default_workers() -> int:
    """One worker per core this process may use, less one for the server itself."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, cores - 1)


class Settings(BaseSettings):
    """How the server runs. `token`: with one set, every mutating request needs
    `Authorization: Bearer <token>`; with `private` as well, every request under `/api`."""

    model_config = SettingsConfigDict(env_prefix="DEXDASH_", extra="ignore", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    workers: int = Field(default_factory=default_workers, ge=1)
    runs_dir: Path = Path("runs")
    backend: Literal["local", "ray"] = "local"
    # The Ray cluster of `backend="ray"` (host:port, or "auto"); None: a local Ray instance.
    ray_address: str | None = None
    # What each Ray actor asks for: a JSON object of Ray resources ('{"GPU": 1}'); None:
    # one CPU (`dexdash.jobs.ray_pool.parse_resources`).
    ray_resources: str | None = None
    # The live 3D viewer (viser): on unless `viewer=False`; `viser_port` is where it starts
    # looking for a free port (0: any).
    viewer: bool = True
    viser_port: int = Field(8080, ge=0, le=65535)
    token: SecretStr | None = None
    # Without a token, a server that listens beyond loopback is refused unless `insecure`.
    insecure: bool = False
    # Every read needs the token too (`dexdash.api.deps.require_token`), and the live viewer
    # listens on loopback only (viser has no token check of its own); needs `token`.
    private: bool = False
    # What a job may name (`dexdash.api.access`): server directories its agent and replay
    # files may lie in (besides uploads and the runs directory), hosts its agents may be
    # fetched from, robot agents it may drive. Comma-separated in `DEXDASH_*` variables.
    checkpoint_dirs: Annotated[tuple[Path, ...], NoDecode] = ()
    allow_agent_urls: Annotated[tuple[str, ...], NoDecode] = ()
    robot_agents: Annotated[tuple[str, ...], NoDecode] = ()
    # Policy servers (`ws://HOST:PORT` agents) a job may evaluate: HOST:PORT or HOST:*.
    allow_policy_servers: Annotated[tuple[str, ...], NoDecode] = ()
    max_upload_bytes: int = Field(512 * 1024 * 1024, ge=1)
    max_download_bytes: int = Field(512 * 1024 * 1024, ge=1)
    # A submission's slow part (a download, the robot agent's answer) runs beside the
    # request handlers, in at most `resolve_threads` threads, for at most `resolve_timeout_s`.
    resolve_threads: int = Field(4, ge=1)
    resolve_timeout_s: float = Field(30.0, gt=0)
    # The largest job this server takes (`dexdash.api.limits`; its bounds by default) and
    # request body it reads (uploads have max_upload_bytes).
    max_episodes_per_job: int = Field(JobLimits.max_episodes_per_job, ge=1)
    max_horizon: int = Field(JobLimits.max_horizon, ge=1)
    max_camera_size: int = Field(JobLimits.max_camera_size, ge=2)
    max_pointcloud_points: int = Field(JobLimits.max_pointcloud_points, ge=1)
    max_request_bytes: int = Field(1024 * 1024, ge=1024)
    # The torch device of the workers' policies: None ("auto": a GPU when there is one),
    # "cpu", "cuda" (worker k on GPU k modulo the GPUs there are) or "cuda:N".
    device: str | None = None
    # Free space the runs directory (and the store in it) keeps: below it, workers stop
    # claiming and new work is refused with 507, until space is freed (`dexdash.io.disk`).
    min_free_mb: float = Field(DEFAULT_MIN_FREE_MB, ge=0)
    # How long running episodes get to finish at shutdown before they are re-queued.
    shutdown_grace_s: float = Field(10.0, ge=0)
    # Server-sent events: how often the store is checked for changes, and the heartbeat.
    events_poll_s: float = Field(0.1, gt=0)
    events_heartbeat_s: float = Field(15.0, gt=0)
    # The experiment trackers every job is logged to once it ends (`dexdash.api.tracking`):
    # `tensorboard:DIR`, `mlflow:TRACKING_URI`, `wandb:PROJECT`; a job's body never sets them.
    log_to: Annotated[tuple[str, ...], NoDecode] = ()
    mlflow_experiment: str | None = None

    @field_validator("token", "ray_address", "ray_resources", "device", mode="before")
    @classmethod
    def _empty_is_none(cls, value: object) -> object:
        return None if value == "" else value

    @field_validator("device")
    @classmethod
    def _device(cls, value: str | None) -> str | None:
        from dexdash.options.values import parse_device

        return parse_device(value)

    @field_validator(
        "checkpoint_dirs",
        "allow_agent_urls",
        "robot_agents",
        "allow_policy_servers",
        "log_to",
        mode="before",
    )
    @classmethod
    def _comma_separated(cls, value: object) -> object:
        if isinstance(value, str):
            return tuple(part.strip() for part in value.split(",") if part.strip())
        return value

    @field_validator("log_to")
    @classmethod
    def _destinations(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        from dexdash.trackers.destination import check_destinations

        return check_destinations("--log_to", value)  # a SpecError is a ValueError

    @field_validator("robot_agents", "allow_policy_servers")
    @classmethod
    def _robot_addresses(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        from dexdash.robot.address import parse_address

        for entry in value:
            host, _, port = entry.rpartition(":")
            if port != "*":
                parse_address(entry)  # ValueError names the form
            elif not host:
                raise ValueError(f"an entry is HOST:PORT or HOST:*; got {entry!r}")
        return value

    @property
    def access(self) -> ServerAccess:
        """What jobs on this server may read, fetch and connect to."""
        return ServerAccess.build(
            runs_dir=self.runs_dir,
            checkpoint_dirs=self.checkpoint_dirs,
            allow_agent_urls=self.allow_agent_urls,
            robot_agents=self.robot_agents,
            policy_servers=self.allow_policy_servers,
        )

    @property
    def limits(self) -> JobLimits:
        """The bounds of a job on this server: the settings `JobLimits` names."""
        return JobLimits(**{bound.name: getattr(self, bound.name) for bound in fields(JobLimits)})

    @property
    def disk(self) -> DiskGuard:
        """The free-space guard of the runs directory."""
        return DiskGuard([self.runs_dir], self.min_free_mb)

    @property
    def listens_beyond_loopback(self) -> bool:
        """Whether `host` is reachable from other machines (not a loopback address)."""
        if self.host == "localhost":
            return False
        try:
            return not ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return True  # a host name: assume it resolves beyond this machine

    @property
    def viewer_host(self) -> str:
        """Where the live viewer listens: `host`, but loopback on a private server (viser
        checks no token; a browser elsewhere reaches it through an SSH tunnel)."""
        return "127.0.0.1" if self.private else self.host

    @property
    def store_path(self) -> Path:
        """The job store, inside the runs directory."""
        return self.runs_dir / STORE_FILENAME

    @property
    def checkpoints_dir(self) -> Path:
        """Uploaded checkpoints, inside the runs directory."""
        return self.runs_dir / "checkpoints"
