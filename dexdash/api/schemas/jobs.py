"""The jobs API's models: a job's request (`JobCreate`, the `dexdash eval` options a job
takes, made from their declarations in `dexdash.spec.EvalSpec`, whose rules apply when the
job is submitted), and
jobs, episodes, artifacts and the event stream's payloads as the API returns them."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import MISSING
from dataclasses import Field as DataclassField
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from dexdash.api.schemas.mirror import mirrors
from dexdash.jobs.feed import EpisodeChange, JobChange
from dexdash.jobs.records import ROBOT_STATS_KEY, JobProgress
from dexdash.options.option import UNSET, Option, Server, default_of, options_of
from dexdash.spec import EvalSpec
from dexdash.stats.early_stop import EarlyStop

__all__ = [
    "MAX_INTEGER",
    "ArtifactPublic",
    "ArtifactsPublic",
    "EpisodeEventPublic",
    "EpisodePublic",
    "EpisodesPublic",
    "JobCreate",
    "JobEventPublic",
    "JobPublic",
    "JobsPublic",
    "LabelChangePublic",
    "ProgressPublic",
]


# The largest integer a field may hold: what the store keeps (SQLite's INTEGER, 8 bytes).
MAX_INTEGER = 2**63 - 1

# `dexdash eval` options a server job does not take, and why (their declarations say).
_NOT_TAKEN = {
    each.name: declared.server
    for each, declared in options_of(EvalSpec)
    if isinstance(declared.server, str)
}


def _job_field(each: DataclassField[Any], declared: Option) -> tuple[Any, Any]:
    """An option as a field of the job request: its JSON type, default, description and
    limits from its declaration. Its bounds are published in the schema (`minimum`,
    `maximum`) and checked by `EvalSpec` when the job is submitted, so that a bad value
    reads as it does on the command line."""
    server = declared.server
    assert isinstance(server, Server)
    check: Any = declared.check
    json_type = check.json_type() if server.json_type is None else server.json_type
    kwargs: dict[str, Any] = {"description": server.help or declared.help, **server.limits}
    item_length = kwargs.pop("item_max_length", None)
    if item_length is not None:  # a list of names, each at most this long
        json_type = list[Annotated[str, Field(max_length=item_length)]]
    bounds = check.bounds() if hasattr(check, "bounds") else {}
    if bounds:
        kwargs["json_schema_extra"] = bounds
    default = default_of(each) if server.default is UNSET else server.default
    if isinstance(default, tuple | list):
        kwargs["default_factory"] = lambda: list(default)
    elif isinstance(default, dict):
        kwargs["default_factory"] = lambda: dict(default)
    elif default is not MISSING:
        kwargs["default"] = default
    return json_type, Field(**kwargs)


def _job_fields() -> dict[str, Any]:
    return {
        each.name: _job_field(each, declared)
        for each, declared in options_of(EvalSpec)
        if declared.taken_by_server
    }


if TYPE_CHECKING:

    class _JobOptions(BaseModel):
        """The fields are made from the declarations when the module is imported."""

        def __getattr__(self, name: str) -> Any: ...

else:
    # The request's fields made from the options a server job takes.
    _JobOptions = create_model(
        "JobOptions", __config__=ConfigDict(extra="forbid", strict=True), **_job_fields()
    )


class JobCreate(_JobOptions):
    """A job: the `dexdash eval` options a server takes (same names and meaning; their
    declarations in `dexdash.spec.EvalSpec`), plus `video` and `priority`. Checked when
    submitted: a bad value is a 422 naming the field."""

    video: bool = Field(False, description="write an MP4 per episode (videos/episode_NNNN.mp4)")
    priority: int = Field(
        0, ge=-1_000_000, le=1_000_000, description="higher runs first; equal: round-robin"
    )

    @model_validator(mode="before")
    @classmethod
    def _flags_not_taken(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for name, why in _NOT_TAKEN.items():
                if name in data:
                    raise ValueError(f"{name} is not taken by the server: {why}")
        return data

    def eval_spec(self, agent: str) -> EvalSpec:
        """The job as `dexdash eval` options, `agent` as the workers load it (an upload's
        file). The server writes one video per episode (`videos/` in the job's folder)."""
        taken = {name: getattr(self, name) for name in _JobOptions.model_fields}
        return EvalSpec(
            **{
                **taken,
                "agent": agent,
                "workers": 1 if self.workers is None else self.workers,
                "per_episode_video": Path("videos") if self.video else None,
                "early_stop": None
                if self.early_stop is None
                else EarlyStop.parse(self.early_stop, flag="early_stop"),
            }
        )

    @classmethod
    def body_of(cls, flags: Mapping[str, Any], *, agent: str) -> dict[str, Any]:
        """The JSON body of a job that runs `dexdash eval`'s `flags` (values by flag name,
        as given: the server checks them) with `agent`. A job takes the flags of its own
        fields; `--video_path` or `--per_episode_video` ask for its videos; `--workers 1`,
        the local default, is left out, so that the job uses the server's whole pool."""
        body = {
            name: flags[name]
            for name in cls.model_fields
            if flags.get(name) is not None and name not in ("agent", "video", "workers")
        }
        for name in ("env_kwargs", "policy_obs_map", "timing"):
            if isinstance(body.get(name), str):
                body[name] = json.loads(body[name])
        if body.get("early_stop") is not None:  # an EarlyStop, or its text: the server checks
            body["early_stop"] = EarlyStop.parse(body["early_stop"]).as_json()
        if "camera_names" in body:
            body["camera_names"] = list(body["camera_names"])
        if flags.get("workers") not in (None, 1):
            body["workers"] = flags["workers"]
        video = bool(flags.get("video_path") or flags.get("per_episode_video"))
        return {"agent": agent, **body, "video": video}


@mirrors(JobProgress, also=("finished",))
class ProgressPublic(BaseModel):
    """A job's episode counts by status (`successes`: completed ones whose verdict is a
    success; `finished`: completed, failed and cancelled)."""

    model_config = ConfigDict(from_attributes=True)


class JobPublic(BaseModel):
    """A job now. `success_rate` is over completed episodes, with its Wilson 95% interval;
    `stats` (GET /api/jobs/{id} only) is the aggregate `dexdash eval --json_path` writes,
    without the per-episode rows (those are GET /api/jobs/{id}/episodes)."""

    id: str
    status: str
    priority: int
    real: bool
    workers: int | None
    n_episodes: int
    created_at: float
    started_at: float | None
    finished_at: float | None
    error: str | None
    spec: dict[str, Any]
    progress: ProgressPublic
    success_rate: float | None
    success_rate_ci95: tuple[float, float] | None
    stats: dict[str, Any] | None = None
    # Why its queued episodes do not start now (a full disk); null when they do.
    waiting: str | None = None
    # What its early-stopping rule decided and when (null: no rule, or not decided yet),
    # and (GET /api/jobs/{id} only) the rule on its episodes now: the interval, its history.
    decision: dict[str, Any] | None = None
    early_stop: dict[str, Any] | None = None


class JobsPublic(BaseModel):
    data: list[JobPublic]
    count: int


class LabelChangePublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    label: bool
    source: str
    by: str
    at: float
    tags: list[str] = Field(default_factory=list, description="failure tags the label named")
    progress: int | None = Field(None, description="how far the episode got, 0-100")
    note: str | None = None


class EpisodePublic(BaseModel):
    """One episode. `stats` is its row of the per-episode table plus robomimic's numbers
    and latency figures (the raw latency samples are left out); `artifacts` maps names to
    paths under the job's artifacts."""

    model_config = ConfigDict(from_attributes=True)

    job_id: str
    index: int
    seed: int
    status: str
    success: bool | None
    label: bool | None
    label_source: str | None
    verdict: bool | None
    label_history: list[LabelChangePublic]
    worker: str | None
    attempts: int
    error: str | None
    started_at: float | None
    finished_at: float | None
    stats: dict[str, Any] | None
    artifacts: dict[str, str]

    @classmethod
    def of(cls, episode: Any) -> EpisodePublic:
        """The public form of an `EpisodeRow`: its stats without the raw latency samples,
        and a robot agent's figures as their table row."""
        public = cls.model_validate(episode, from_attributes=True)
        if episode.stats is None:
            return public
        stats = {
            k: v
            for k, v in episode.stats.items()
            if k not in ("policy_latencies_s", "policy_server_s")
        }
        if ROBOT_STATS_KEY in stats:  # its per-step samples are for the stats, not the row
            from dexdash.robot.episode_timing import EpisodeTiming

            stats[ROBOT_STATS_KEY] = EpisodeTiming.from_json(stats[ROBOT_STATS_KEY]).row()
        return public.model_copy(update={"stats": stats})


@mirrors(JobChange, types={"progress": ProgressPublic})
class JobEventPublic(BaseModel):
    """The data of a `job` event of `GET /api/events`: a job's status and counts changed."""

    model_config = ConfigDict(from_attributes=True)


# An episode's verdict takes its label's place: the success that counts is what is published.
@mirrors(
    EpisodeChange,
    names=("job_id", "index", "status", "attempts", "worker", "success", "verdict", "label_source"),
)
class EpisodeEventPublic(BaseModel):
    """The data of an `episode` event: an episode's state changed (a label correction
    included)."""

    model_config = ConfigDict(from_attributes=True)


class EpisodesPublic(BaseModel):
    data: list[EpisodePublic]
    count: int


class ArtifactPublic(BaseModel):
    name: str
    size_bytes: int


class ArtifactsPublic(BaseModel):
    job_id: str
    data: list[ArtifactPublic]
