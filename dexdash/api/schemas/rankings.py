"""Agents ranked: sweeps (one spec over several agents) and the leaderboard of a task."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, Field, model_validator
from pydantic.json_schema import SkipJsonSchema

from dexdash.api.schemas.jobs import JobCreate
from dexdash.spec import MAX_AGENT_LENGTH

__all__ = [
    "MAX_SWEEP_AGENTS",
    "BradleyTerryPublic",
    "LeaderboardAgentPublic",
    "LeaderboardPublic",
    "PairCountPublic",
    "RatePublic",
    "SweepComparisonPublic",
    "SweepCreate",
    "SweepPointPublic",
    "SweepPublic",
    "SweepsPublic",
]

MAX_SWEEP_AGENTS = 64


class SweepCreate(JobCreate):
    """A sweep: the fields of a job, with `agents` (two or more, e.g. every checkpoint of
    a training run) in place of `agent`. Every agent runs the same episodes (the same
    seed: drawn once when none is given); a bad field or agent is a 422 and nothing is
    stored."""

    agent: SkipJsonSchema[str] = Field("", exclude=True)  # one per job: `agents`
    agents: list[Annotated[str, Field(max_length=MAX_AGENT_LENGTH)]] = Field(
        min_length=2,
        max_length=MAX_SWEEP_AGENTS,
        description="the agents to evaluate, each as a job's agent (checkpoint paths on the "
        "server, upload:<id>, URLs, ...); ordered by training epoch when every checkpoint "
        "says it",
    )

    @model_validator(mode="before")
    @classmethod
    def _agents_not_agent(cls, data: Any) -> Any:
        if isinstance(data, dict) and "agent" in data:
            raise ValueError("a sweep takes agents: [...] (two or more), not agent")
        return data

    @model_validator(mode="after")
    def _distinct(self) -> SweepCreate:
        repeated = sorted({a for a in self.agents if self.agents.count(a) > 1})
        if repeated:
            raise ValueError(f"agents lists {', '.join(map(repr, repeated))} more than once")
        if self.early_stop is not None and "versus" in self.early_stop:
            raise ValueError(
                "a sweep's jobs may stop early against a target rate; a versus rule names "
                "one job (submit that comparison as a job)"
            )
        return self

    def job(self, agent: str, seed: int) -> JobCreate:
        """The job of one agent of the sweep."""
        fields = self.model_dump(exclude={"agent", "agents"}, exclude_unset=True)
        return JobCreate.model_validate({**fields, "agent": agent, "seed": seed}, strict=False)


class SweepPointPublic(BaseModel):
    """One agent of a sweep: its job and how it did so far (completed episodes)."""

    job_id: str
    agent: str
    epoch: int | None
    status: str
    n: int
    successes: int
    success_rate: float | None
    ci95: tuple[float, float] | None


class SweepComparisonPublic(BaseModel):
    """The best against the runner-up: the exact McNemar test on their paired episodes."""

    test: str
    p_value: float
    n_pairs: int
    discordant: tuple[int, int]
    alpha: float
    distinguishable: bool
    tied: bool = Field(
        description="the runner-up has the best's success rate: the best is the tie-break's "
        "(the higher interval bound, then the earlier epoch)"
    )


class SweepPublic(BaseModel):
    """A sweep now: its points in epoch order, the best (highest rate; ties: the higher
    interval bound, then the earlier epoch), the runner-up, and whether they differ."""

    id: str
    created_at: float
    status: str
    seed: int | None
    job_ids: list[str]
    points: list[SweepPointPublic]
    best: SweepPointPublic | None
    runner_up: SweepPointPublic | None
    comparison: SweepComparisonPublic | None


class SweepsPublic(BaseModel):
    """Sweeps, newest first."""

    data: list[SweepPublic]
    count: int


class RatePublic(BaseModel):
    """A success rate over `n` completed episodes with its Wilson 95% interval."""

    job_id: str | None = None
    n: int
    successes: int
    success_rate: float
    ci95: tuple[float, float]


class BradleyTerryPublic(BaseModel):
    """An agent's Bradley-Terry log-strength (mean zero over the ranked agents) with its
    95% interval, and its rank (1: strongest)."""

    score: float
    ci95: tuple[float, float]
    rank: int


class LeaderboardAgentPublic(BaseModel):
    agent: str
    jobs: list[str]
    best: RatePublic
    pooled: RatePublic
    bt: BradleyTerryPublic | None
    bt_preference: BradleyTerryPublic | None = Field(
        None, description="Bradley-Terry on the preferences of duels (not on successes)"
    )


class PairCountPublic(BaseModel):
    """Paired episodes of two agents where exactly one succeeded: who won how often."""

    a: str
    b: str
    wins_a: int
    wins_b: int


class LeaderboardPublic(BaseModel):
    """The leaderboard of `task` (null: no job ran any task yet); `tasks` lists every task
    that jobs ran, most used first."""

    task: str | None
    tasks: list[str]
    agents: list[LeaderboardAgentPublic]
    n_pairs: int
    comparisons: list[PairCountPublic]
    n_preferences: int = Field(
        0, description="pairs of ended duels on the task with a preference (ties included)"
    )
