"""What `GET /api/jobs/{id}/episodes/{index}/observations` returns: the camera images and
point cloud an episode's policy sees, live (from the viewer) and recorded (its HDF5 file)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

__all__ = ["ObservationKeyPublic", "ObservationsPublic"]


class ObservationKeyPublic(BaseModel):
    """One vision observation key of an episode."""

    key: str = Field(description="the observation key: `<camera>_image` or `pointcloud`")
    kind: Literal["image", "pointcloud"]
    camera: str | None = Field(None, description="the camera of an image")
    shape: list[int] = Field(description="one step's shape as the policy saw it")
    step: int | None = Field(
        None, description="live: the control step of the newest frame received"
    )
    url: str | None = Field(
        None,
        description="an image's PNG: live, the newest (`.../latest.png`); recorded, a template "
        "with `{step}` (`.../steps/{step}.png`); null for a point cloud (shown by the viewer)",
    )


class ObservationsPublic(BaseModel):
    """An episode's vision keys: `live` while (or after) it runs and the viewer has frames
    of it, `recorded` when its HDF5 holds observations (the job ran with `dataset_obs`)."""

    job_id: str
    episode_index: int
    episode_status: str
    live: list[ObservationKeyPublic]
    recorded: list[ObservationKeyPublic]
    recorded_steps: int = Field(0, description="observations stored: steps 0 to n - 1")
