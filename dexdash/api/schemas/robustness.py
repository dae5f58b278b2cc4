"""Robustness runs: an agent unperturbed (the control) and under factor levels, on the same
seeds, each level tested against the control."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field, model_validator

from dexdash.api.schemas.jobs import JobCreate
from dexdash.perturbation import DEFAULT_GRID, check_grid

__all__ = [
    "MAX_ROBUSTNESS_LEVELS",
    "RobustnessControlPublic",
    "RobustnessCreate",
    "RobustnessPublic",
    "RobustnessRowPublic",
    "RobustnessRunsPublic",
]

MAX_ROBUSTNESS_LEVELS = 64


class RobustnessCreate(JobCreate):
    """A robustness run: the fields of a job (without `perturb`), and `factors`, the levels
    of each perturbation factor to run (`"default"`: a small grid over every factor). The
    control and every level run the same episodes (the same seed: drawn once when none is
    given); a bad field, factor or level is a 422 and nothing is stored."""

    factors: dict[str, list[Any]] | str = Field(
        description="{factor: [levels]} (the factors and their ranges: dexdash.perturbation."
        "FACTORS), or 'default' for a level or two of every factor",
    )

    @model_validator(mode="after")
    def _levels(self) -> RobustnessCreate:
        if self.perturb:
            raise ValueError(
                "a robustness run's control is unperturbed and each level perturbs one factor; "
                "drop perturb and give the levels in factors"
            )
        if self.early_stop is not None and "versus" in self.early_stop:
            raise ValueError("a robustness run's jobs may stop early against a target rate only")
        grid = DEFAULT_GRID if self.factors == "default" else self.factors
        if isinstance(grid, str):
            raise ValueError(
                f"factors must be an object of factor -> levels or 'default'; got {grid!r}"
            )
        checked = check_grid("factors", grid)
        if sum(len(levels) for levels in checked.values()) > MAX_ROBUSTNESS_LEVELS:
            raise ValueError(f"factors: at most {MAX_ROBUSTNESS_LEVELS} levels in all")
        self.factors = {name: list(levels) for name, levels in checked.items()}
        return self

    def job(self, perturb: dict[str, Any], seed: int) -> JobCreate:
        """The job of one run (the control: `perturb` {})."""
        fields = self.model_dump(exclude={"factors", "perturb"}, exclude_unset=True)
        return JobCreate.model_validate({**fields, "perturb": perturb, "seed": seed}, strict=False)


class RobustnessControlPublic(BaseModel):
    """The unperturbed control: its job and rate so far (completed episodes)."""

    job_id: str
    status: str
    n: int
    successes: int
    success_rate: float | None
    interval: tuple[float, float] | None


class RobustnessRowPublic(RobustnessControlPublic):
    """One factor level against the control, on their paired episodes: `delta` the level's
    rate minus the control's, `p_value` the exact McNemar test's, Holm-corrected across
    the rows (`p_value_unadjusted`: the row's own)."""

    factor: str
    level: Any
    n_pairs: int
    discordant: tuple[int, int] = Field(description="(control only, level only) successes")
    delta: float | None
    p_value: float
    p_value_unadjusted: float
    differs: bool


class RobustnessPublic(BaseModel):
    """A robustness run now: the control, a row per level, and the test that judged them."""

    id: str
    created_at: float
    status: str
    agent: str
    seed: int | None
    control: RobustnessControlPublic
    rows: list[RobustnessRowPublic]
    test: dict[str, Any] = Field(
        description="the test (mcnemar_exact), its correction across the rows (holm), alpha"
    )


class RobustnessRunsPublic(BaseModel):
    """Robustness runs, newest first."""

    data: list[RobustnessPublic]
    count: int
