"""`/api/jobs`: submit, list, inspect and cancel jobs; their episodes and artifact files."""

from __future__ import annotations

import mimetypes
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import FileResponse
from starlette.concurrency import run_in_threadpool

from dexdash.api.deps import CoreDep, SettingsDep, StoreDep, TrustedDep
from dexdash.api.errors import ArtifactNameError, UnknownArtifactError
from dexdash.api.redact import redact
from dexdash.api.schemas import (
    MAX_INTEGER,
    SUBMIT_ERRORS,
    ArtifactPublic,
    ArtifactsPublic,
    EpisodePublic,
    EpisodesPublic,
    ErrorPublic,
    JobCreate,
    JobPublic,
    JobsPublic,
    ProgressPublic,
    error_responses,
)
from dexdash.api.submit import submit_job
from dexdash.jobs import JobProgress, JobRow
from dexdash.jobs.artifacts import ERRORS_DIR, job_stats
from dexdash.jobs.store import Store
from dexdash.stats.rates import wilson_interval

router = APIRouter(prefix="/jobs", tags=["jobs"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such job"},
}
_MEDIA_TYPES = {".hdf5": "application/x-hdf5", ".json": "application/json", ".txt": "text/plain"}


def _job_public(
    store: Store,
    job: JobRow,
    *,
    with_stats: bool = False,
    progress: JobProgress | None = None,
    trusted: bool = True,
    waiting: str | None = None,
) -> JobPublic:
    """The job as the API shows it; `waiting` (why queued work does not start: a full
    disk) is told on an unfinished job that has queued episodes."""
    progress = store.job_progress(job.id) if progress is None else progress
    rate = ci95 = None
    if progress.completed:
        rate = progress.successes / progress.completed
        ci95 = wilson_interval(progress.successes, progress.completed)
    stats = None
    if with_stats:
        stats = job_stats(store, job.id)
        if stats is not None:
            stats.pop("episodes", None)
    public = JobPublic(
        **asdict(job),
        progress=ProgressPublic.model_validate(progress, from_attributes=True),
        success_rate=rate,
        success_rate_ci95=ci95,
        stats=stats,
        waiting=waiting if progress.queued and not job.finished else None,
        early_stop=store.early_stop(job.id) if with_stats else None,
    )
    if trusted:
        return public
    return public.model_copy(
        update={
            "spec": redact(public.spec),
            "error": redact(public.error),
            "stats": redact(stats),
            "waiting": redact(public.waiting),
        }
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses=error_responses({**SUBMIT_ERRORS, 422: "a field is invalid"}),
)
async def create_job(
    body: JobCreate, request: Request, core: CoreDep, settings: SettingsDep
) -> JobPublic:
    """Queue a job. The agent is read (safely) and every field checked first: a bad one
    is a 422 naming it, a file, URL or robot agent this server does not allow a 403, a
    download or robot agent that does not answer in time a 504, a disk below the server's
    `--min_free_mb` (or a read-only server) a 507; nothing is stored."""
    core.check_takes_work()
    job = await submit_job(core.store, body, settings=settings, resolver=core.resolver)
    if job.real:
        url = f"{request.base_url}operator/{job.id}"  # the address the server answers at
        print(f"dexdash: job {job.id} runs on a real robot; its operator: {url}", file=sys.stderr)
    return await run_in_threadpool(_job_public, core.store, job)


@router.get("")
def list_jobs(
    core: CoreDep,
    trusted: TrustedDep,
    status: Annotated[str | None, Query(description="only jobs with this status")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_INTEGER)] = 0,
) -> JobsPublic:
    """Jobs, newest first; `count` is the number of jobs matching `status` in all. The jobs
    of a duel that runs blind at a robot are left out until it ends."""
    store = core.store
    blind = store.duels.blind()  # the jobs of a duel that runs blind are not listed
    jobs = [j for j in store.list_jobs(status, limit=limit, offset=offset) if j.id not in blind]
    hidden = sum(status in (None, store.get_job(j).status) for j in blind)
    progress = store.jobs_progress([j.id for j in jobs])  # one read for the whole page
    waiting = core.waiting_reason()
    return JobsPublic(
        data=[
            _job_public(store, j, progress=progress[j.id], trusted=trusted, waiting=waiting)
            for j in jobs
        ],
        count=store.count_jobs(status) - hidden,
    )


@router.get("/{job_id}", responses=_ERRORS)
def get_job(job_id: str, core: CoreDep, trusted: TrustedDep) -> JobPublic:
    """The job, its progress and its stats so far (with the Wilson interval), and why its
    queued episodes wait, if they do. Without the token (when the server has one) paths
    and tracebacks are cut (`dexdash.api.redact`)."""
    job = core.store.get_job(job_id)
    return _job_public(
        core.store, job, with_stats=True, trusted=trusted, waiting=core.waiting_reason()
    )


@router.delete(
    "/{job_id}",
    responses={**_ERRORS, 409: {"model": ErrorPublic, "description": "the job already ended"}},
)
def cancel_job(job_id: str, store: StoreDep) -> JobPublic:
    """Cancel the job: queued episodes are dropped, running ones stop within one control
    step; finished episodes are kept. Cancelling a cancelled job is a no-op."""
    return _job_public(store, store.cancel_job(job_id), with_stats=True)


@router.get("/{job_id}/episodes", responses=_ERRORS)
def list_episodes(
    job_id: str,
    store: StoreDep,
    trusted: TrustedDep,
    status: Annotated[str | None, Query(description="only episodes with this status")] = None,
) -> EpisodesPublic:
    """The job's episodes in index order (an error's traceback cut to its last line
    without the token, when the server has one)."""
    episodes = [EpisodePublic.of(e) for e in store.episodes(job_id, status=status)]
    if not trusted:
        episodes = [_episode_for_stranger(e) for e in episodes]
    return EpisodesPublic(data=episodes, count=len(episodes))


def _episode_for_stranger(episode: EpisodePublic) -> EpisodePublic:
    """The episode without the server's details: its traceback, the host and PID in its
    worker's name and in the label history's `by` (`dexdash.api.redact`)."""
    history = [h.model_copy(update={"by": redact(h.by)}) for h in episode.label_history]
    return episode.model_copy(
        update={"error": redact(episode.error), "worker": redact(episode.worker),
                "label_history": history}
    )  # fmt: skip


def _job_dir(settings: SettingsDep, store: Store, job_id: str) -> Path:
    job = store.get_job(job_id)  # 404 for an unknown job
    return (settings.runs_dir / job.id).resolve()


@router.get("/{job_id}/artifacts", responses=_ERRORS)
def list_artifacts(job_id: str, store: StoreDep, settings: SettingsDep) -> ArtifactsPublic:
    """The job's files (names relative to its folder)."""
    job_dir = _job_dir(settings, store, job_id)
    files = []
    if job_dir.is_dir():
        for path in sorted(job_dir.rglob("*")):
            rel = path.relative_to(job_dir)
            if path.is_file() and not any(part.startswith(".") for part in rel.parts):
                files.append(ArtifactPublic(name=rel.as_posix(), size_bytes=path.stat().st_size))
    return ArtifactsPublic(job_id=job_id, data=files)


@router.get(
    "/{job_id}/artifacts/{name:path}",
    response_class=FileResponse,
    responses={
        200: {"description": "the file"},
        400: {"model": ErrorPublic, "description": "the name leaves the job's folder"},
        404: {"model": ErrorPublic, "description": "no such job or file"},
    },
)
def get_artifact(
    job_id: str, name: str, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> FileResponse:
    """One of the job's files: `stats.json`, `episodes/episode_0000.hdf5`,
    `videos/episode_0000.mp4`, `errors/episode_0000.txt` (tracebacks: with the token, when
    the server has one). The name must stay inside the job's folder."""
    job_dir = _job_dir(settings, store, job_id)
    if "\x00" in name or "\\" in name:
        raise ArtifactNameError(f"artifact name {name!r} holds a NUL or a backslash")
    path = (job_dir / name).resolve()
    if not path.is_relative_to(job_dir) or path == job_dir:
        raise ArtifactNameError(
            f"artifact name {name!r} leaves the job's folder; names are relative to it"
        )
    # The gate is decided on the resolved name, so `./errors/..`, `x/../errors/..` or a
    # link into errors/ need the token as `errors/..` does.
    if not trusted and path.relative_to(job_dir).parts[0] == ERRORS_DIR:
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="a job's error files (tracebacks) need 'Authorization: Bearer <token>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if not path.is_file():
        raise UnknownArtifactError(
            f"job {job_id} has no artifact {name!r}; see GET /api/jobs/{job_id}/artifacts"
        )
    media_type = _MEDIA_TYPES.get(path.suffix) or mimetypes.guess_type(path.name)[0]
    return FileResponse(path, media_type=media_type or "application/octet-stream")
