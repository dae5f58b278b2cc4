"""`/api/jobs/{id}/episodes/{index}/observations`: what an episode's policy sees.

Live: the newest camera image of each key the episode's worker sent to the viewer (a few
times a second, PNG on the wire: served as it came). Recorded: the image of any step from
the episode's HDF5 file, for jobs that ran with `dataset_obs`. Like the episode's video and
HDF5 (`GET .../artifacts/...`), these are served without the token; their messages name
files relative to the job's folder, never by their path on the server.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path
from fastapi.responses import Response

from dexdash.api.deps import CoreDep, SettingsDep
from dexdash.api.schemas import ErrorPublic, ObservationKeyPublic, ObservationsPublic
from dexdash.jobs.artifacts import episode_artifact_names
from dexdash.viz.observations import IMAGE_SUFFIX, ImageFrame
from dexdash.viz.recorded_obs import (
    ObservationNotFoundError,
    read_recorded_vision,
    recorded_image_png,
)

router = APIRouter(prefix="/jobs", tags=["observations"])

_PNG: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/png": {}}, "description": "the image, PNG"}
}
_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such job, episode, key or step"},
}
IndexPath = Annotated[int, Path(ge=0, le=2**31 - 1)]
KeyPath = Annotated[str, Path(max_length=200, pattern=r"^[A-Za-z0-9_.-]+$")]


def _camera(key: str) -> str | None:
    return key[: -len(IMAGE_SUFFIX)] if key.endswith(IMAGE_SUFFIX) else None


def _base(job_id: str, index: int) -> str:
    return f"/api/jobs/{job_id}/episodes/{index}/observations"


def _hdf5_name(index: int) -> str:
    return episode_artifact_names(index)["hdf5"]


@router.get("/{job_id}/episodes/{index}/observations", responses=_ERRORS)
def list_observations(
    job_id: str, index: IndexPath, core: CoreDep, settings: SettingsDep
) -> ObservationsPublic:
    """The episode's camera images and point cloud: the ones the viewer has live frames of
    (`live`, with the step of the newest) and the ones its HDF5 file holds (`recorded`, of
    `recorded_steps` steps). Both empty: the policy reads no images or cloud, or they were
    neither sent (no viewer) nor recorded (no `dataset_obs`)."""
    episode = core.store.get_episode(job_id, index)  # 404 for an unknown job or episode
    base = _base(episode.job_id, index)
    live = []
    if core.viewer is not None:
        for key, frame in sorted(core.viewer.observations(episode.job_id, index).items()):
            if isinstance(frame, ImageFrame):
                shape = [frame.source_height, frame.source_width, 3]
                url: str | None = f"{base}/{key}/latest.png"
            else:
                shape, url = [frame.source_points, 6], None
            live.append(
                ObservationKeyPublic(
                    key=key,
                    kind=frame.kind,
                    camera=_camera(key),
                    shape=shape,
                    step=frame.step,
                    url=url,
                )
            )
    recorded: list[ObservationKeyPublic] = []
    steps = 0
    path = settings.runs_dir / episode.job_id / _hdf5_name(index)
    if path.is_file():
        vision = read_recorded_vision(path, name=_hdf5_name(index), episode_index=index)
        steps = vision.n_steps
        recorded = [
            ObservationKeyPublic(
                key=key,
                kind=kind,
                camera=_camera(key),
                shape=list(vision.shapes[key]),
                url=f"{base}/{key}/steps/{{step}}.png" if kind == "image" else None,
            )
            for key, kind in vision.keys.items()
        ]
    return ObservationsPublic(
        job_id=episode.job_id,
        episode_index=index,
        episode_status=episode.status,
        live=live,
        recorded=recorded,
        recorded_steps=steps,
    )


@router.get(
    "/{job_id}/episodes/{index}/observations/{key}/latest.png",
    response_class=Response,
    responses={**_PNG, **_ERRORS},
)
def latest_image(job_id: str, index: IndexPath, key: KeyPath, core: CoreDep) -> Response:
    """The newest image of camera key `key` (`agentview_image`) the viewer received from the
    running (or just finished) episode; a 404 before its first one or without the viewer."""
    episode = core.store.get_episode(job_id, index)
    viewer = core.viewer
    frames = {} if viewer is None else viewer.observations(episode.job_id, index)
    frame = frames.get(key)
    if not isinstance(frame, ImageFrame):
        images = sorted(k for k, f in frames.items() if isinstance(f, ImageFrame))
        why = (
            "this server runs without the live viewer"
            if viewer is None
            else f"live images of it: {', '.join(images) or 'none (yet)'}"
        )
        raise ObservationNotFoundError(
            f"episode {episode.job_id}/{index} has sent no image {key!r}; {why}"
        )
    return Response(
        frame.png,
        media_type="image/png",
        headers={"Cache-Control": "no-store", "X-Dexdash-Step": str(frame.step)},
    )


@router.get(
    "/{job_id}/episodes/{index}/observations/{key}/steps/{step}.png",
    response_class=Response,
    responses={**_PNG, **_ERRORS},
)
def recorded_image(
    job_id: str,
    index: IndexPath,
    key: KeyPath,
    step: Annotated[int, Path(ge=0, le=2**31 - 1)],
    core: CoreDep,
    settings: SettingsDep,
) -> Response:
    """The image of camera key `key` the policy saw before action `step`, from the
    episode's HDF5 file (recorded when the job ran with `dataset_obs`)."""
    episode = core.store.get_episode(job_id, index)
    name = _hdf5_name(index)
    png = recorded_image_png(
        settings.runs_dir / episode.job_id / name, key, step, name=name, episode_index=index
    )
    return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=60"})
