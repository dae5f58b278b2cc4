"""`/api/jobs/{id}/export`: a job's completed episodes as a dataset of another format, one
tar stream (`dexdash export --server URL --job ID` unpacks it)."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from dexdash.api.deps import SettingsDep, StoreDep
from dexdash.api.schemas import ErrorPublic
from dexdash.errors import DatasetError

router = APIRouter(prefix="/jobs", tags=["jobs"])

_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/x-tar": {}}, "description": "the dataset folder as a tar"},
    404: {"model": ErrorPublic, "description": "no such job"},
    422: {"model": ErrorPublic, "description": "the job's episodes make no dataset (the reason)"},
}


@router.get("/{job_id}/export", response_class=StreamingResponse, responses=_RESPONSES)
def export_job(
    job_id: str,
    store: StoreDep,
    settings: SettingsDep,
    format: Annotated[Literal["lerobot"], Query(description="the dataset format")] = "lerobot",
    task: Annotated[str | None, Query(description="every episode's task string")] = None,
) -> StreamingResponse:
    """The job's completed episodes (their HDF5 files, in index order) as a LeRobotDataset
    (v3.0): a tar of one folder, `<job_id>-lerobot/`. Built whole before the reply starts,
    so a job whose episodes make no dataset is refused (422) with the reason."""
    from dexdash.io.lerobot_export import export_lerobot, iter_tar

    job = store.get_job(job_id)  # 404 for an unknown job
    job_dir = settings.runs_dir / job.id
    sources = [
        job_dir / e.artifacts["hdf5"]
        for e in store.episodes(job.id, status="completed")
        if "hdf5" in e.artifacts and (job_dir / e.artifacts["hdf5"]).is_file()
    ]
    if not sources:
        raise DatasetError(f"job {job.id} has no completed episode with its HDF5 file yet")
    name = f"{job.id}-{format}"
    workdir = Path(tempfile.mkdtemp(prefix=".export-"))
    try:
        export_lerobot(sources, workdir / name, task=task)
    except BaseException:
        shutil.rmtree(workdir, ignore_errors=True)
        raise

    def stream() -> Iterator[bytes]:
        try:
            yield from iter_tar(workdir / name, arcname=name)
        finally:
            shutil.rmtree(workdir, ignore_errors=True)

    return StreamingResponse(
        stream(),
        media_type="application/x-tar",
        headers={"Content-Disposition": f'attachment; filename="{name}.tar"'},
    )
