"""The operator API's models: what a real-robot job asks its operator, and the answers."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from dexdash.api.schemas.jobs import MAX_INTEGER, EpisodePublic
from dexdash.jobs.labels import MAX_NOTE, MAX_TAG, MAX_TAGS, LabelDetails

__all__ = [
    "OPERATOR_ACTIONS",
    "OperatorAction",
    "OperatorAnswer",
    "OperatorResultPublic",
    "PromptPublic",
    "PromptStatePublic",
]


class PromptPublic(BaseModel):
    """A question to the operator: `message` says it in words, `choices` are the answers
    the operator endpoint takes for it (`{"action": ...}` bodies)."""

    id: int
    job_id: str
    episode_index: int | None
    kind: str
    message: str
    choices: list[dict[str, Any]]
    tags: list[str] = Field(
        default_factory=list,
        description="a label prompt's failure tags to offer (the task's taxonomy); a label "
        "may name others too",
    )
    created_at: float
    pending: bool
    answer: Any
    answered_at: float | None
    answered_by: str | None
    withdrawn_at: float | None


class PromptStatePublic(BaseModel):
    """What the operator of a job is asked now: the question the job waits on (`ready`,
    `label` or `confirm`), and the offer to stop the running episode, each None if none."""

    job_id: str
    status: str
    prompt: PromptPublic | None
    stop: PromptPublic | None


OPERATOR_ACTIONS = ("ready", "stop", "label", "confirm")


class OperatorAnswer(BaseModel):
    """What an answer to an operator's question may carry: `success` (a label's verdict),
    `proceed` (a confirm's), a label's failure `tags` (the task's or free ones), `progress`
    (0-100: how far the episode got) and `note`, and `by`, who answers (default: the
    client's address). `action` says which question it answers."""

    model_config = ConfigDict(extra="forbid")

    action: str
    success: bool | None = None
    proceed: bool | None = None
    tags: list[Annotated[str, Field(min_length=1, max_length=MAX_TAG)]] | None = Field(
        None, max_length=MAX_TAGS
    )
    progress: int | None = Field(None, ge=0, le=100)
    note: str | None = Field(None, max_length=MAX_NOTE)
    by: str | None = Field(None, min_length=1, max_length=200)

    @model_validator(mode="after")
    def _fits_action(self) -> OperatorAnswer:
        if self.action == "label" and self.success is None:
            raise ValueError("action 'label' needs success: true or false")
        if self.action == "confirm" and self.proceed is None:
            raise ValueError("action 'confirm' needs proceed: true (continue) or false (abort)")
        if self.success is not None and self.action != "label":
            raise ValueError(f"success is only for action 'label', not {self.action!r}")
        if self.proceed is not None and self.action != "confirm":
            raise ValueError(f"proceed is only for action 'confirm', not {self.action!r}")
        said = [k for k in ("tags", "progress", "note") if getattr(self, k) is not None]
        if said and self.action != "label":
            raise ValueError(f"{', '.join(said)}: only for action 'label', not {self.action!r}")
        return self

    def details(self) -> LabelDetails:
        """The label's tags, progress and note, checked."""
        return LabelDetails.check(tags=self.tags, progress=self.progress, note=self.note)


class OperatorAction(OperatorAnswer):
    """An operator's answer. `ready`: start the episode asked about; `stop`: stop the
    running episode; `label` with `success`: the verdict of the episode that just ended, or
    with `episode` a correction of a finished episode's label (sim episodes too: the
    automatic judgement is kept beside it); `confirm` with `proceed`: go on (or not) with a
    checkpoint trained for another env. A label may say more: failure `tags` (the task's or
    free ones), `progress` (0-100: how far the episode got) and a `note`. `prompt_id` pins
    the question answered (a browser sends the one it showed): if someone answered it
    first, the reply is 409 with their answer. `by` names who answers (default: the
    client's address)."""

    action: Literal["ready", "stop", "label", "confirm"]
    episode: int | None = Field(None, ge=0, le=MAX_INTEGER)
    prompt_id: int | None = Field(None, ge=1, le=MAX_INTEGER)


class OperatorResultPublic(BaseModel):
    """What an operator action did: the prompt it answered (None for a label correction)
    and the episode as it stands (for labels)."""

    action: str
    prompt: PromptPublic | None
    episode: EpisodePublic | None
