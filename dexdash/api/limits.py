"""How large a job may be on this server: steps, camera images, point clouds, episodes.

`dexdash.spec.EvalSpec` and the env's typed kwargs (`dexdash.sim.options`) bound what a run
can be at all; a server that many people submit to bounds it further, so that one job cannot
pin a worker for days or ask for gigapixel frames. Each bound is a `Settings` field (a
`DEXDASH_*` variable); a job beyond one is a 422 naming the field and the bound.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dexdash.errors import SpecError
from dexdash.rollout.plan import RunPlan

__all__ = ["JobLimits"]


@dataclass(frozen=True)
class JobLimits:
    """The largest job this server takes (see the module docstring): each bound is the
    `Settings` field of its name."""

    max_episodes_per_job: int = 10_000
    max_horizon: int = 100_000
    max_camera_size: int = 1024
    max_pointcloud_points: int = 65_536

    def check_count(self, n_rollouts: int) -> None:
        """SpecError when `n_rollouts` is beyond the bound."""
        self._check("--n_rollouts", n_rollouts, "max_episodes_per_job")

    def _check(self, name: str, value: Any, bound_name: str) -> None:
        bound = getattr(self, bound_name)
        if isinstance(value, int) and value > bound:
            raise SpecError(
                f"{name} must be <= {bound} on this server; got {value} (the server's "
                f"DEXDASH_{bound_name.upper()})"
            )

    def check(self, plan: RunPlan) -> None:
        """SpecError naming the first field of `plan` beyond a bound."""
        kwargs: dict[str, Any] = plan.env_args.get("env_kwargs") or {}
        checks: list[tuple[str, Any, str]] = [
            ("--n_rollouts", plan.n_rollouts, "max_episodes_per_job"),
            ("--horizon", plan.horizon, "max_horizon"),
            ("env_kwargs.camera_height", kwargs.get("camera_height"), "max_camera_size"),
            ("env_kwargs.camera_width", kwargs.get("camera_width"), "max_camera_size"),
        ]
        if kwargs.get("pointcloud"):
            checks.append(
                ("env_kwargs.pointcloud_points", kwargs.get("pointcloud_points"),
                 "max_pointcloud_points")
            )  # fmt: skip
        if plan.video is not None:
            checks += [
                ("--camera_height", plan.video.height, "max_camera_size"),
                ("--camera_width", plan.video.width, "max_camera_size"),
            ]
        for name, value, bound_name in checks:
            self._check(name, value, bound_name)
