"""`/api/jobs/{id}/prompt` and `/api/jobs/{id}/operator`: a real-robot job driven over HTTP.

The worker running the job asks through `dexdash.jobs.store_operator.StoreOperator`; these routes
show its questions and take the answers. The first answer to a prompt wins: a second one
gets 409 with the recorded answer (`prompt` in the error body). A `label` with `episode`
and no pending question corrects a finished episode's label (sim or real); the store keeps
every label with who gave it and when (and its failure tags, progress and note), and the
episode's HDF5 file is updated to match.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from dexdash.api.deps import EventsDep, SettingsDep, StoreDep
from dexdash.api.events import Event, episode_event, job_event
from dexdash.api.schemas import (
    EpisodePublic,
    ErrorPublic,
    OperatorAction,
    OperatorAnswer,
    OperatorResultPublic,
    PromptPublic,
    PromptStatePublic,
)
from dexdash.jobs import (
    BLOCKING_PROMPT_KINDS,
    EpisodeRow,
    JobRow,
    PromptAlreadyAnswered,
    PromptRow,
    StateError,
)
from dexdash.jobs.artifacts import JobFiles
from dexdash.jobs.feed import JobChange
from dexdash.jobs.store import Store

__all__ = ["answered_by", "failure_tags", "prompt_answer", "prompt_public", "router"]

router = APIRouter(prefix="/jobs", tags=["operator"])

_ANSWERS = {
    "ready": lambda body: {"ready": True},
    "stop": lambda body: {"stop": True},
    "label": lambda body: {"success": body.success, **_said(body)},
    "confirm": lambda body: {"proceed": body.proceed},
}


def _said(body: OperatorAnswer) -> dict[str, Any]:
    """A label's tags, progress and note, those given."""
    details = body.details().to_json()
    return {k: v for k, v in details.items() if v not in (None, [])}


def answered_by(body: OperatorAnswer, request: Request) -> str:
    """Who answers: the body's `by`, else the client's address."""
    client = request.client
    return body.by or (f"http:{client.host}" if client is not None else "http")


def prompt_answer(kind: str, body: OperatorAnswer) -> dict[str, Any]:
    """What the store records as the answer of `body` to a prompt of `kind`."""
    return _ANSWERS[kind](body)


_CHOICES: dict[str, list[dict[str, Any]]] = {
    "ready": [{"action": "ready"}],
    "stop": [{"action": "stop"}],
    "label": [{"action": "label", "success": True}, {"action": "label", "success": False}],
    "confirm": [{"action": "confirm", "proceed": True}, {"action": "confirm", "proceed": False}],
}


def _message(prompt: PromptRow, job: JobRow) -> str:
    k = prompt.episode_index
    if prompt.kind == "ready":
        return f"Ready for episode {k}?"
    if prompt.kind == "stop":
        return f"Episode {k} is running: stop it?"
    if prompt.kind == "label":
        return f"Episode {k} has ended: success?"
    expected, got = job.plan.env_mismatch or ("?", "?")
    return f"The checkpoint was trained for env {got!r}, not {expected!r}: continue?"


def failure_tags(task: str) -> tuple[str, ...]:
    """The failure tags task `task` offers its operator (none for an unknown task)."""
    from dexdash.sim.tasks import task_types

    known = task_types().get(task)
    return () if known is None else known.failure_tags


def prompt_public(prompt: PromptRow, job: JobRow) -> PromptPublic:
    return PromptPublic(
        id=prompt.id,
        job_id=prompt.job_id,
        episode_index=prompt.episode_index,
        kind=prompt.kind,
        message=_message(prompt, job),
        choices=_CHOICES[prompt.kind],
        tags=list(failure_tags(job.plan.task)) if prompt.kind == "label" else [],
        created_at=prompt.created_at,
        pending=prompt.pending,
        answer=prompt.answer,
        answered_at=prompt.answered_at,
        answered_by=prompt.answered_by,
        withdrawn_at=prompt.withdrawn_at,
    )


_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such job"}
}


@router.get("/{job_id}/prompt", responses=_ERRORS)
def get_prompt(job_id: str, store: StoreDep) -> PromptStatePublic:
    """What the job's operator is asked now (a pending prompt survives page reloads)."""
    job = store.get_job(job_id)
    pending = [p for p in store.prompts.of_job(job.id) if p.pending]
    blocking = [p for p in pending if p.kind in BLOCKING_PROMPT_KINDS]
    stops = [p for p in pending if p.kind == "stop"]
    return PromptStatePublic(
        job_id=job.id,
        status=job.status,
        prompt=prompt_public(blocking[-1], job) if blocking else None,
        stop=prompt_public(stops[-1], job) if stops else None,
    )


@router.get("/{job_id}/prompts", responses=_ERRORS)
def list_prompts(job_id: str, store: StoreDep) -> list[PromptPublic]:
    """Every question the job asked, oldest first, with who answered what and when."""
    job = store.get_job(job_id)
    return [prompt_public(p, job) for p in store.prompts.of_job(job.id)]


def _target(store: Store, job: JobRow, body: OperatorAction) -> PromptRow | None:
    """The prompt `body` answers; None for a label correction. Raises 409 (with the recorded
    answer when there is one) if there is nothing of that kind to answer."""
    if body.prompt_id is not None:
        prompt = store.prompts.get(body.prompt_id)
        if prompt.job_id != job.id or prompt.kind != body.action:
            raise StateError(
                f"prompt {prompt.id} is a {prompt.kind!r} prompt of job {prompt.job_id}; "
                f"it does not take action {body.action!r} for job {job.id}"
            )
        return prompt
    same = [
        p
        for p in store.prompts.of_job(job.id)
        if p.kind == body.action and (body.episode is None or p.episode_index == body.episode)
    ]
    pending = [p for p in same if p.pending]
    if pending:
        return pending[-1]
    if body.action == "label" and body.episode is not None:
        return None  # a correction of a finished episode's label
    answered = [p for p in same if p.answered_at is not None]
    if answered:
        raise PromptAlreadyAnswered(answered[-1])
    waiting = [p.kind for p in store.prompts.of_job(job.id) if p.pending]
    hint = (
        "; to correct a finished episode's label, give its index as episode"
        if body.action == "label"
        else ""
    )
    raise StateError(
        f"job {job.id} ({job.status}) asks no {body.action!r} question now"
        + (f" (it waits on: {', '.join(waiting)})" if waiting else "")
        + hint
    )


def _label_events(store: Store, episode: EpisodeRow) -> list[Event]:
    """The events of a corrected label: the episode, and its job's new counts."""
    job = store.get_job(episode.job_id)
    change = JobChange(job.id, job.status, job.error, store.job_progress(job.id))
    return [episode_event(episode), job_event(change)]


@router.post(
    "/{job_id}/operator",
    responses={
        **_ERRORS,
        409: {
            "model": ErrorPublic,
            "description": "answered already (the body's `prompt` holds the answer that "
            "counts), or nothing of that kind is asked now",
        },
    },
)
def operate(
    job_id: str,
    body: OperatorAction,
    request: Request,
    store: StoreDep,
    settings: SettingsDep,
    events: EventsDep,
) -> OperatorResultPublic:
    """Answer the job's operator prompt: ready, stop, label (success) or confirm (proceed)."""
    job = store.get_job(job_id)
    by = answered_by(body, request)
    prompt = _target(store, job, body)
    if prompt is None:
        assert body.episode is not None and body.success is not None
        episode = store.set_label(job.id, body.episode, body.success, by=by, details=body.details())
        JobFiles(settings.runs_dir, job.id).relabel(episode)
        events.publish_threadsafe(_label_events(store, episode))
        return OperatorResultPublic(
            action=body.action, prompt=None, episode=EpisodePublic.of(episode)
        )
    answered = store.prompts.answer(prompt.id, _ANSWERS[body.action](body), by=by)
    labelled = None
    if answered.episode_index is not None and body.action == "label":
        labelled = EpisodePublic.of(store.get_episode(job.id, answered.episode_index))
    return OperatorResultPublic(
        action=body.action, prompt=prompt_public(answered, job), episode=labelled
    )
