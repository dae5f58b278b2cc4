"""A job's, a sweep's and a robustness run's report page and episode table:
`GET /api/jobs/{id}/report` (the page `dexdash report` writes) and
`GET /api/jobs/{id}/episodes.csv`, and the same under /api/sweeps and /api/robustness.
Without the token (when the server has one), paths and tracebacks are redacted."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response

from dexdash.api.deps import SettingsDep, StoreDep, TrustedDep
from dexdash.api.job_record import (
    record_of_job,
    record_of_robustness_jobs,
    record_of_sweep_jobs,
)
from dexdash.api.redact import redact
from dexdash.api.schemas.system import error_responses
from dexdash.jobs.store import Store
from dexdash.report.page import report_page
from dexdash.trackers.record import EpisodeRow, RunRecord
from dexdash.trackers.robustness import RobustnessRecord

router = APIRouter(tags=["reports"])

_JOB = error_responses({404: "no such job"})
_SWEEP = error_responses({404: "no such sweep"})
_ROBUSTNESS = error_responses({404: "no such robustness run"})
_CSV = "text/csv; charset=utf-8"


def _shown(record: RunRecord, *, trusted: bool) -> RunRecord:
    if trusted:
        return record
    episodes = tuple(replace(e, error=redact(e.error)) for e in record.episodes)
    return replace(record, settings=redact(dict(record.settings)), episodes=episodes)


def _robustness(store: Store, run_id: str, runs_dir: Path, *, trusted: bool) -> RobustnessRecord:
    record = record_of_robustness_jobs(store, store.robustness.get(run_id), runs_dir)
    return RobustnessRecord(
        run=_shown(record.run, trusted=trusted),
        levels=tuple((f, level, _shown(r, trusted=trusted)) for f, level, r in record.levels),
    )


def _page(
    request: Request, record: RunRecord | RobustnessRecord, *, title: str, job_dir: Path
) -> HTMLResponse:
    """The report of a job's record (or a robustness run's, its control's job at `job_dir`),
    its videos linked to the job's artifacts and their poster frames read from `job_dir`."""
    base = str(request.base_url).rstrip("/")

    def href(episode: EpisodeRow) -> str | None:
        if episode.video is None:
            return None
        return f"{base}/api/jobs/{job_dir.name}/artifacts/{episode.video}"

    page = report_page(
        record,
        title=title,
        video_href=href,
        video_file=lambda e: None if e.video is None else job_dir / e.video,
    )
    return HTMLResponse(page)


@router.get("/jobs/{job_id}/report", response_class=HTMLResponse, responses=_JOB)
def job_report(
    job_id: str, request: Request, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> HTMLResponse:
    """The job as one self-contained HTML page: its settings, success rate and interval,
    the dashboard's plots, a row per completed episode with its video's poster frame."""
    record = _shown(record_of_job(store, store.get_job(job_id), settings.runs_dir), trusted=trusted)
    return _page(request, record, title=f"dexdash job {job_id}", job_dir=settings.runs_dir / job_id)


@router.get("/jobs/{job_id}/episodes.csv", responses=_JOB)
def job_episodes_csv(
    job_id: str, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> Response:
    """The job's completed episodes as CSV: index, seed, success, steps, seconds,
    latency_ms, error, video (its artifact name), and the latest label's tags (joined by
    "; "), progress and note."""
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


@router.get("/robustness/{run_id}/report", response_class=HTMLResponse, responses=_ROBUSTNESS)
def robustness_report(
    run_id: str, request: Request, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> HTMLResponse:
    """The robustness run as one self-contained HTML page: the control's job as a job's
    report, with each level's rate, interval, delta and Holm-adjusted p as a plot and a
    table."""
    record = _robustness(store, run_id, settings.runs_dir, trusted=trusted)
    job_dir = settings.runs_dir / str(record.run.settings["job"])  # the control's
    return _page(request, record, title=f"dexdash robustness run {run_id}", job_dir=job_dir)


@router.get("/robustness/{run_id}/episodes.csv", responses=_ROBUSTNESS)
def robustness_episodes_csv(
    run_id: str, store: StoreDep, settings: SettingsDep, trusted: TrustedDep
) -> Response:
    """Every run's completed episodes as CSV, each row led by its factor and level (empty
    for the control's)."""
    record = _robustness(store, run_id, settings.runs_dir, trusted=trusted)
    return Response(record.csv_text(), media_type=_CSV)
