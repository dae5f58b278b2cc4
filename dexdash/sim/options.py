"""The env kwargs each env takes, as typed models: names, types, ranges and choices.

`SimEnvOptions` are `BimanualEnv`'s keyword arguments (the robot env's extend them:
`dexdash.robot.real_env.RealEnvOptions`); each env class names its model (`options`), and
`dexdash.env.check_env_args` validates `--env_kwargs` with it before anything is built, so
`{"camera_height": -1}` or `{"real": "yes"}` is refused at once, naming the field. The
ranges are what the env can do at all (a 4096-pixel camera, a million cloud points); a
server bounds them further (`dexdash.api.limits`). Light: pydantic only.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt

from dexdash.contract import CAMERAS, HAND_CONVENTIONS, OBJECT_SETS, ROBOT_VISUALS

__all__ = [
    "MAX_CAMERA_SIZE",
    "MAX_POINTCLOUD_POINTS",
    "MAX_SEED",
    "SimEnvOptions",
]

MAX_CAMERA_SIZE = 4096
MAX_POINTCLOUD_POINTS = 1_000_000
MAX_SEED = 2**63 - 1  # what a seed can be stored as (SQLite's INTEGER)

Camera = Literal[CAMERAS]  # type: ignore[valid-type]
HandConvention = Literal[HAND_CONVENTIONS]  # type: ignore[valid-type]
RobotVisual = Literal[ROBOT_VISUALS]  # type: ignore[valid-type]
ObjectSet = Literal[OBJECT_SETS]  # type: ignore[valid-type]
Pixels = Annotated[StrictInt, Field(ge=1, le=MAX_CAMERA_SIZE)]


class SimEnvOptions(BaseModel):
    """`BimanualEnv(task, **kwargs)`'s kwargs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    hand_convention: HandConvention = "dexcap"
    objects: ObjectSet = "train"
    camera_names: Annotated[tuple[Camera, ...], Field(max_length=len(CAMERAS))] = ()
    camera_height: Pixels = 128
    camera_width: Pixels = 128
    pointcloud: StrictBool = False
    pointcloud_camera: Camera = "agentview"
    pointcloud_points: Annotated[StrictInt, Field(ge=1, le=MAX_POINTCLOUD_POINTS)] = 1024
    real: StrictBool = False
    robot_visual: RobotVisual = "meshes"
    seed: Annotated[StrictInt, Field(ge=0, le=MAX_SEED)] | None = None
