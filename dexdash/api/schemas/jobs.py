"""The jobs API's models: a job's request (`JobCreate`, the `dexdash eval` flags a job
takes; their rules are `dexdash.spec.EvalSpec`'s, applied when the job is submitted), and
jobs, episodes, artifacts and the event stream's payloads as the API returns them."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from dexdash.jobs.records import ROBOT_STATS_KEY
from dexdash.rollout.early_stop import EarlyStop
from dexdash.spec import (
    DEFAULT_CAMERA_NAMES,
    DEFAULT_CAMERA_SIZE,
    DEFAULT_FPS,
    DEFAULT_N_ROLLOUTS,
    DEFAULT_VIDEO_SKIP,
    EvalSpec,
)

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
    "PromptEventPublic",
]


# The largest integer a field may hold: what the store keeps (SQLite's INTEGER, 8 bytes).
MAX_INTEGER = 2**63 - 1
MAX_AGENT_LENGTH = 4096  # a path or URL
MAX_NAME_LENGTH = 100  # a task or camera name

# `dexdash eval` flags a server job does not take, and why.
_NOT_TAKEN = {
    "video_path": "the server writes one video per episode under runs/<job_id>/videos/ "
    "(pass video: true; fetch them from /api/jobs/{id}/artifacts)",
    "per_episode_video": "the server writes one video per episode under runs/<job_id>/videos/ "
    "(pass video: true)",
    "dataset_path": "the server writes each episode's HDF5 under runs/<job_id>/episodes/ "
    "(fetch them from /api/jobs/{id}/artifacts)",
    "json_path": "the server writes the job's stats to runs/<job_id>/stats.json and returns "
    "them from GET /api/jobs/{id}",
    "error_path": "a failed episode's traceback is in GET /api/jobs/{id}/episodes and in its "
    "errors/ artifact",
    "render": "every job's running episode is shown by the server's live viewer "
    "(GET /api/viewer; POST /api/viewer/show to pick one)",
    "hz": "measuring the action rate (--hz) is done by `dexdash eval`, not the server",
    "trust_checkpoint": "never taken over HTTP: the server loads checkpoints only with the "
    "safe loader",
    "device": "the server's workers run on the server's --device",
}


class JobCreate(BaseModel):
    """A job: the `dexdash eval` flags (same names and meaning), plus `workers` and
    `priority`. Checked when submitted: a bad value is a 422 naming the field."""

    model_config = ConfigDict(extra="forbid", strict=True)

    agent: str = Field(
        max_length=MAX_AGENT_LENGTH,
        description="a .pth checkpoint path on the server, 'demo', 'expert', "
        "'replay:<dataset.hdf5>', an http(s) URL, hf://<owner>/<repo>/<file> or a policy "
        "server ws://HOST:PORT (one the server allows: --allow_policy_servers)",
    )
    env: str | None = Field(
        None,
        max_length=MAX_NAME_LENGTH,
        description="task (lift_box, pick_place); default: the checkpoint's",
    )
    n_rollouts: int = Field(DEFAULT_N_ROLLOUTS, description="number of episodes")
    horizon: int | None = Field(
        None, description="steps per episode; default: the checkpoint's, else the task's"
    )
    seed: int | None = Field(
        None, description="base seed (episode i: derived from it and i); default: drawn"
    )
    env_kwargs: dict[str, Any] = Field(
        default_factory=dict, description="kwargs updating the checkpoint env's"
    )
    camera_names: list[Annotated[str, Field(max_length=MAX_NAME_LENGTH)]] = Field(
        default_factory=lambda: list(DEFAULT_CAMERA_NAMES),
        max_length=16,
        description="cameras of the video",
    )
    camera_height: int = Field(DEFAULT_CAMERA_SIZE, description="video height per camera (px)")
    camera_width: int = Field(DEFAULT_CAMERA_SIZE, description="video width per camera (px)")
    video: bool = Field(False, description="write an MP4 per episode (videos/episode_NNNN.mp4)")
    video_skip: int = Field(DEFAULT_VIDEO_SKIP, description="render every N steps")
    fps: float = Field(DEFAULT_FPS, description="video frame rate")
    dataset_obs: bool = Field(False, description="also write obs/next_obs to the episode HDF5")
    dp_eval_steps: int | None = Field(
        None, description="diffusion policy only: denoising steps at inference"
    )
    workers: int | None = Field(
        None, description="most episodes of this job at once (default: as many as free)"
    )
    batch_size: int | None = Field(
        None,
        description="episodes a worker runs in lockstep, one policy call per step for all "
        "(default: 16 for a network, 1 for the expert, a replay and a real robot)",
    )
    robot: str | None = Field(
        None,
        max_length=300,
        description="HOST:PORT of a `dexdash robot-agent`: the job runs on that robot "
        "(a real-robot job: the operator confirms, stops and labels each episode)",
    )
    policy_obs_map: dict[str, Any] | None = Field(
        None,
        description="policy server agents (ws://): dexdash obs key -> server key, or -> "
        '{"key": K, "resize": [H, W]} / {"key": K, "const": V}; default: every key as it is',
    )
    policy_action_horizon: int | None = Field(
        None,
        description="policy server agents (ws://): actions of each chunk to execute "
        "(default: the server's action_horizon, else the chunk's length)",
    )
    early_stop: dict[str, Any] | None = Field(
        None,
        description='stop once decided: {"target": RATE} (the success rate above or below '
        'RATE) or {"versus": JOB_ID} (better or worse than a job on the same task and seeds; '
        'seed defaults to that job\'s), with "level" the error rate (0.05); at most '
        "n_rollouts episodes",
    )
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
        """The job as `dexdash eval` flags, `agent` as the workers load it (an upload's
        file). The server writes one video per episode (`videos/` in the job's folder)."""
        return EvalSpec(
            agent=agent,
            n_rollouts=self.n_rollouts,
            horizon=self.horizon,
            env=self.env,
            env_kwargs=self.env_kwargs,
            video_skip=self.video_skip,
            camera_names=tuple(self.camera_names),
            camera_height=self.camera_height,
            camera_width=self.camera_width,
            dataset_obs=self.dataset_obs,
            seed=self.seed,
            dp_eval_steps=self.dp_eval_steps,
            workers=1 if self.workers is None else self.workers,
            batch_size=self.batch_size,
            fps=self.fps,
            per_episode_video=Path("videos") if self.video else None,
            robot=self.robot,
            policy_obs_map=self.policy_obs_map,
            policy_action_horizon=self.policy_action_horizon,
            early_stop=None
            if self.early_stop is None
            else EarlyStop.parse(self.early_stop, flag="early_stop"),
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
        for name in ("env_kwargs", "policy_obs_map"):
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


class ProgressPublic(BaseModel):
    """A job's episode counts by status (`successes`: completed ones whose verdict is a
    success; `finished`: completed, failed and cancelled)."""

    model_config = ConfigDict(from_attributes=True)

    n_episodes: int
    queued: int
    running: int
    completed: int
    failed: int
    cancelled: int
    successes: int
    finished: int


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


class JobEventPublic(BaseModel):
    """The data of a `job` event of `GET /api/events`: a job's status and counts changed."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    status: str
    error: str | None
    progress: ProgressPublic


class EpisodeEventPublic(BaseModel):
    """The data of an `episode` event: an episode's state changed (a label correction
    included)."""

    model_config = ConfigDict(from_attributes=True)

    job_id: str
    index: int
    status: str
    attempts: int
    worker: str | None
    success: bool | None
    verdict: bool | None
    label_source: str | None


class PromptEventPublic(BaseModel):
    """The data of a `prompt` event: the operator is asked something (status `pending`), or
    a question was answered or withdrawn."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    job_id: str
    episode_index: int | None
    kind: str
    status: str
    answer: Any
    answered_by: str | None


class EpisodesPublic(BaseModel):
    data: list[EpisodePublic]
    count: int


class ArtifactPublic(BaseModel):
    name: str
    size_bytes: int


class ArtifactsPublic(BaseModel):
    job_id: str
    data: list[ArtifactPublic]
