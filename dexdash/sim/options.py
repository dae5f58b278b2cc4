"""The env kwargs each env takes, as typed models: names, types, ranges and choices.

`SimEnvOptions` are `BimanualEnv`'s keyword arguments (the robot env's extend the shared ones:
`dexdash.robot.real_env.RealEnvOptions`); each env class names its model (`options`), and
`dexdash.env.check_env_args` validates `--env_kwargs` with it before anything is built, so
`{"camera_height": -1}` or `{"real": "yes"}` is refused at once, naming the field. The
ranges are what the env can do at all (a 4096-pixel camera, a million cloud points); a
server bounds them further (`dexdash.api.limits`). Light: pydantic only.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt, field_validator

from dexdash.contract import CAMERAS, HAND_CONVENTIONS, OBJECT_SETS, ROBOT_VISUALS

__all__ = [
    "MAX_CAMERA_SIZE",
    "MAX_POINTCLOUD_POINTS",
    "MAX_SEED",
    "SharedEnvOptions",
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


class SharedEnvOptions(BaseModel):
    """The kwargs of the simulator's and the robot's envs alike."""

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


class SimEnvOptions(SharedEnvOptions):
    """`BimanualEnv(task, **kwargs)`'s kwargs."""

    # The perturbation factors (`dexdash.perturbation.FACTORS`), by name: a simulated
    # world's alone.
    perturb: dict[str, Any] | None = None

    @field_validator("perturb")
    @classmethod
    def _known_factors(cls, value: dict[str, Any] | None) -> dict[str, Any] | None:
        from dexdash.perturbation import check_perturb

        return None if value is None else check_perturb("perturb", value)
