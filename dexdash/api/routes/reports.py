"""A job's and a sweep's report page and episode table: `GET /api/jobs/{id}/report` (the
page `dexdash report` writes) and `GET /api/jobs/{id}/episodes.csv`, and the same for
sweeps. Without the token (when the server has one), paths and tracebacks are redacted."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response

from dexdash.api.deps import SettingsDep, StoreDep, TrustedDep
from dexdash.api.job_record import record_of_job, record_of_sweep_jobs
from dexdash.api.redact import redact
from dexdash.api.schemas.system import error_responses
from dexdash.report.page import report_page
from dexdash.trackers.record import EpisodeRow, RunRecord

router = APIRouter(tags=["reports"])

_JOB = error_responses({404: "no such job"})
_SWEEP = error_responses({404: "no such sweep"})
_CSV = "text/csv; charset=utf-8"


def _shown(record: RunRecord, *, trusted: bool) -> RunRecord:
    if trusted:
        return record
    episodes = tuple(replace(e, error=redact(e.error)) for e in record.episodes)
    return replace(record, settings=redact(dict(record.settings)), episodes=episodes)


def _artifact_links(request: Request, job_id: str) -> Any:
    base = str(request.base_url).rstrip("/")

    def href(episode: EpisodeRow) -> str | None:
        return (
            None if episode.video is None else f"{base}/api/jobs/{job_id}/artifacts/{episode.video}"
        )

    return href


@router.get("/jobs/{job_id}/report", response_class=HTMLResponse, responses=_JOB)
def job_report(
    job_id: str, request: Request, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> HTMLResponse:
    """The job as one self-contained HTML page: its settings, success rate and interval,
    the dashboard's plots, a row per completed episode with its video's poster frame."""
    job = store.get_job(job_id)
    record = _shown(record_of_job(store, job, settings.runs_dir), trusted=trusted)
    job_dir = settings.runs_dir / job.id
    page = report_page(
        record,
        title=f"dexdash job {job.id}",
        video_href=_artifact_links(request, job.id),
        video_file=lambda e: None if e.video is None else job_dir / e.video,
    )
    return HTMLResponse(page)


@router.get("/jobs/{job_id}/episodes.csv", responses=_JOB)
def job_episodes_csv(
    job_id: str, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> Response:
    """The job's completed episodes as CSV: index, seed, success, steps, seconds,
    latency_ms, error, video (its artifact name)."""
    record = _shown(record_of_job(store, store.get_job(job_id), settings.runs_dir), trusted=trusted)
    return Response(record.csv_text(), media_type=_CSV)


@router.get("/sweeps/{sweep_id}/report", response_class=HTMLResponse, responses=_SWEEP)
def sweep_report(
    sweep_id: str, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> HTMLResponse:
    """The sweep as one self-contained HTML page: the success rate by checkpoint, the best
    against the runner-up, a row per checkpoint."""
    sweep = record_of_sweep_jobs(store, store.sweeps.get(sweep_id), settings.runs_dir)
    if not trusted:
        sweep = replace(sweep, points=tuple(_shown(p, trusted=False) for p in sweep.points))
    return HTMLResponse(report_page(sweep, title=f"dexdash sweep {sweep_id}"))


@router.get("/sweeps/{sweep_id}/episodes.csv", responses=_SWEEP)
def sweep_episodes_csv(
    sweep_id: str, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> Response:
    """Every checkpoint's completed episodes as CSV, each row led by its agent and epoch."""
    sweep = record_of_sweep_jobs(store, store.sweeps.get(sweep_id), settings.runs_dir)
    if not trusted:
        sweep = replace(sweep, points=tuple(_shown(p, trusted=False) for p in sweep.points))
    return Response(sweep.csv_text(), media_type=_CSV)
