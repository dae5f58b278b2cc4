"""Blind A/B duels: the request, a duel as its operator may see it, and its result."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, model_validator
from pydantic.json_schema import SkipJsonSchema

from dexdash.api.schemas.jobs import JobCreate
from dexdash.api.schemas.operator import OperatorAnswer
from dexdash.api.schemas.rankings import RatePublic, SweepCreate
from dexdash.spec import MAX_AGENT_LENGTH

__all__ = [
    "DUEL_ACTIONS",
    "MAX_PAIRS",
    "DuelCreate",
    "DuelEStopPublic",
    "DuelOperatorAction",
    "DuelPairPublic",
    "DuelPromptPublic",
    "DuelPublic",
    "DuelResultPublic",
    "DuelSidePublic",
    "DuelsPublic",
]

MAX_PAIRS = 1000


class DuelCreate(SweepCreate):
    """A duel: the fields of a job, with `agents` (exactly two: A and B) in place of `agent`
    and `n_pairs` in place of `n_rollouts`. Pair i runs both agents from episode i's seed
    (on a robot, from the start the operator resets to), in an order drawn for the pair."""

    n_rollouts: SkipJsonSchema[int] = Field(1, exclude=True)  # one episode per pair: n_pairs
    agents: list[Annotated[str, Field(max_length=MAX_AGENT_LENGTH)]] = Field(
        min_length=2, max_length=2, description="the two agents, A and B, as jobs name them"
    )
    n_pairs: int = Field(10, ge=1, le=MAX_PAIRS, description="pairs of episodes to run")

    @model_validator(mode="before")
    @classmethod
    def _pairs_not_rollouts(cls, data: Any) -> Any:
        if isinstance(data, dict):
            if "agent" in data:
                raise ValueError("a duel takes agents: [A, B], not agent")
            if "n_rollouts" in data:
                raise ValueError("a duel takes n_pairs (one episode of each agent per pair)")
            if data.get("early_stop") is not None:
                raise ValueError("a duel runs all its pairs: early_stop is not taken")
        return data

    def job(self, agent: str, seed: int) -> JobCreate:
        """The job of one agent of the duel: one episode per pair."""
        fields = self.model_dump(exclude={"agent", "agents", "n_pairs"}, exclude_unset=True)
        body = {**fields, "agent": agent, "seed": seed, "n_rollouts": self.n_pairs}
        return JobCreate.model_validate(body, strict=False)


class DuelSidePublic(BaseModel):
    """One episode of a pair, as `policy` 1 (run first) or 2; `agent` and `job_id` only
    once the duel has ended (or for a duel nobody watches)."""

    policy: Literal[1, 2]
    agent: str | None
    job_id: str | None
    episode_index: int
    status: str
    success: bool | None
    progress: int | None
    tags: list[str]


class DuelPairPublic(BaseModel):
    """A pair: its seed, its two episodes in the order they run, the preference (`1`, `2`
    or `tie`: of its policies; None until known) and who gave it."""

    index: int
    seed: int
    sides: list[DuelSidePublic]
    preference: str | None
    preference_by: str | None


class DuelResultPublic(BaseModel):
    """A finished duel: the agents (A, B) with their wins, the ties and the sign test on the
    preferences, each agent's success rate and the exact McNemar test on the pairs'
    successes, and each agent's mean progress (None without progress scores)."""

    agents: list[str]
    preference_rule: str = Field(description="who preferred: `operator`, or simulation's rule")
    n_pairs: int
    wins: list[int]
    ties: int
    sign_test_p: float
    success: list[RatePublic]
    discordant: tuple[int, int]
    mcnemar_p: float
    progress: list[float | None]


class DuelPublic(BaseModel):
    """A duel now. While a duel at a robot runs it is `blind`: nothing in it names an agent
    or a job (the policies are "policy 1" and "policy 2" of each pair)."""

    id: str
    created_at: float
    status: str
    real: bool
    robot_agent: bool = Field(description="it runs on a robot agent (which has an e-stop)")
    blind: bool
    task: str
    seed: int
    horizon: int
    n_pairs: int
    agents: list[str] | None
    job_ids: list[str] | None
    pairs: list[DuelPairPublic]
    result: DuelResultPublic | None


class DuelsPublic(BaseModel):
    """Duels, newest first (blind ones without their agents)."""

    data: list[DuelPublic]
    count: int


# What a duel asks its operator (`GET /api/duels/{id}/prompt`): each kind but `wait` and
# `ended` is answered by the action of the same name.
DUEL_ACTIONS = ("reset", "stop", "label", "confirm", "preference")
DUEL_PROMPTS = (*DUEL_ACTIONS, "wait", "ended")


class DuelPromptPublic(BaseModel):
    """What the operator of a duel is asked now, naming its policies only by their place
    in the pair: `reset` (reset the scene to the pair's start, then start policy `policy`),
    `stop` (the policy runs: stop it), `label` (its episode has ended: success, and tags,
    progress, note), `preference` (of the pair's policies: 1, 2 or tie), `confirm` (go on
    with a checkpoint trained for another env), `wait` (nothing to do now) or `ended`.
    `choices` are the bodies `POST /api/duels/{id}/operator` takes for it."""

    duel_id: str
    status: str
    kind: Literal["reset", "stop", "label", "confirm", "preference", "wait", "ended"]
    pair: int | None
    policy: Literal[1, 2] | None
    seed: int | None = Field(description="the pair's start: the seed both policies start from")
    message: str
    choices: list[dict[str, Any]]
    tags: list[str] = Field(
        default_factory=list, description="a label's failure tags to offer (the task's)"
    )


class DuelOperatorAction(OperatorAnswer):
    """An answer to what the duel asks now: `reset` (the scene is at the pair's start:
    start), `stop`, `label` (with `success`, and `tags`, `progress`, `note` as for a job),
    `confirm` (with `proceed`) or `preference` (with `preference`: `1`, `2` or `tie`).
    `pair` and `policy` pin the question answered (a browser sends those it showed): if the
    duel asks something else now, the reply is 409 and nothing is recorded."""

    action: Literal["reset", "stop", "label", "confirm", "preference"]
    preference: Literal["1", "2", "tie"] | None = None
    pair: int | None = Field(None, ge=0, le=MAX_PAIRS)
    policy: Literal[1, 2] | None = None

    @model_validator(mode="after")
    def _preference_fits(self) -> DuelOperatorAction:
        if self.action == "preference" and self.preference is None:
            raise ValueError("action 'preference' needs preference: '1', '2' or 'tie'")
        if self.preference is not None and self.action != "preference":
            raise ValueError(f"preference is only for action 'preference', not {self.action!r}")
        return self


class DuelEStopPublic(BaseModel):
    """The duel's robot after an e-stop: latched or not, and why."""

    estopped: bool
    reason: str | None
