"""`/api/duels/{id}/prompt` and `/api/duels/{id}/operator`: a duel at a robot, driven by its
operator without being told which agent runs.

The duel's two jobs ask their questions as any real-robot job does (prompts in the store,
`dexdash.jobs.store_operator`); these routes show them as the duel's and take the answers,
naming the policies only by their place in the pair ("policy 1" runs first). Per pair the
operator resets the scene to the pair's start and starts policy 1, stops it, labels it,
does the same for policy 2 from the same start, then says which did better (`preference`,
recorded in `store.duels`; the next pair waits for it). `POST /api/duels/{id}/estop`
latches the e-stop of the duel's robot agent (`dexdash.api.routes.robot`). Nothing these
routes return names an agent, a checkpoint, a job or a prompt id: an answer that comes too
late is told so in the duel's words.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, Request

from dexdash.api.deps import StoreDep
from dexdash.api.routes.operator import answered_by, failure_tags, prompt_answer
from dexdash.api.routes.robot import EStop
from dexdash.api.schemas import ErrorPublic
from dexdash.api.schemas.duels import DuelEStopPublic, DuelOperatorAction, DuelPromptPublic
from dexdash.jobs import BLOCKING_PROMPT_KINDS, PromptClosed, PromptRow, StateError
from dexdash.jobs.duels import DuelRow, duel_status
from dexdash.jobs.records import JOB_FINAL
from dexdash.jobs.store import Store
from dexdash.robot import client
from dexdash.stats.duel import POLICY_ANSWERS

__all__ = ["router"]

router = APIRouter(prefix="/duels", tags=["duels"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such duel"},
}
_KINDS = {"ready": "reset", "stop": "stop", "label": "label", "confirm": "confirm"}


@dataclass(frozen=True)
class _Asked:
    """What the duel asks now: the kind, about which pair and policy, and the job's prompt
    an answer goes to (None for a preference, `wait` and `ended`)."""

    kind: str
    status: str
    pair: int | None = None
    policy: int | None = None
    prompt: PromptRow | None = None

    def describe(self) -> str:
        if self.pair is None:
            return repr(self.kind)
        of = "" if self.policy is None else f" of policy {self.policy}"
        return f"{self.kind!r}{of} in pair {self.pair}"


def _asked(store: Store, duel: DuelRow) -> _Asked:
    jobs = [store.get_job(job_id) for job_id in duel.job_ids]
    status = duel_status(duel, [job.status for job in jobs])
    if status in JOB_FINAL:
        return _Asked("ended", status)
    pending = [p for job in jobs for p in store.prompts.of_job(job.id) if p.pending]
    blocking = [p for p in pending if p.kind in BLOCKING_PROMPT_KINDS]
    for prompt in blocking or [p for p in pending if p.kind == "stop"]:
        index = prompt.episode_index
        if index is None:  # a job-wide question: about the episode it is running
            running = store.episodes(prompt.job_id, status="running")
            index = running[0].index if running else None
        policy = None if index is None else duel.policy_of(prompt.job_id, index)
        return _Asked(_KINDS[prompt.kind], status, index, policy, prompt)
    if duel.real:
        episodes = [store.episodes(job.id) for job in jobs]
        for index in range(duel.n_pairs):
            pair = [episodes[k][index] for k in (0, 1)]
            done = all(e.status == "completed" and e.verdict is not None for e in pair)
            if done and index not in duel.answers:
                return _Asked("preference", status, index)
    return _Asked("wait", status)


# What each question says, by kind (`reset` of policy 2 says more: the start is policy 1's;
# a `confirm` may come before the episode it is about is known).
_MESSAGES = {
    "reset": "Pair {pair}: reset the scene to this pair's start (seed {seed}), then start "
    "policy {policy}.",
    "reset2": "Pair {pair}: reset the scene to the start policy 1 began from (seed {seed}), "
    "then start policy {policy}.",
    "stop": "Pair {pair}: policy {policy} is running. Stop it when it is done or cannot go on.",
    "label": "Pair {pair}: policy {policy} has ended. Success?",
    "confirm": "Pair {pair}: policy {policy}'s checkpoint was trained for another env. Continue?",
    "confirm_any": "A policy's checkpoint was trained for another env. Continue?",
    "preference": "Pair {pair}: which policy did better?",
    "ended": "The duel has ended: its result names the agents.",
    "wait": "Nothing to do now: the robot is getting the next policy ready.",
}


def _message(asked: _Asked, seed: int | None) -> str:
    kind = asked.kind
    if kind == "reset" and asked.policy == 2:
        kind = "reset2"
    elif kind == "confirm" and asked.policy is None:  # asked before its episode was claimed
        kind = "confirm_any"
    return _MESSAGES[kind].format(pair=asked.pair, policy=asked.policy, seed=seed)


def _choices(asked: _Asked) -> list[dict[str, Any]]:
    pinned = {"action": asked.kind, "pair": asked.pair, "policy": asked.policy}
    if asked.kind == "label":
        return [{**pinned, "success": True}, {**pinned, "success": False}]
    if asked.kind == "confirm":
        return [{**pinned, "proceed": True}, {**pinned, "proceed": False}]
    if asked.kind == "preference":
        return [
            {"action": "preference", "pair": asked.pair, "preference": a} for a in POLICY_ANSWERS
        ]
    if asked.kind in ("reset", "stop"):
        return [pinned]
    return []


def _prompt_public(store: Store, duel: DuelRow, asked: _Asked) -> DuelPromptPublic:
    seed = None
    if asked.pair is not None:
        seed = store.get_episode(duel.job_ids[0], asked.pair).seed
    task = store.get_job(duel.job_ids[0]).plan.task
    return DuelPromptPublic(
        duel_id=duel.id,
        status=asked.status,
        kind=asked.kind,
        pair=asked.pair,
        policy=asked.policy,
        seed=seed,
        message=_message(asked, seed),
        choices=_choices(asked),
        tags=list(failure_tags(task)) if asked.kind == "label" else [],
    )


@router.get("/{duel_id}/prompt", responses=_ERRORS)
def get_duel_prompt(duel_id: str, store: StoreDep) -> DuelPromptPublic:
    """What the duel's operator is asked now (the same after a page reload)."""
    duel = store.duels.get(duel_id)
    return _prompt_public(store, duel, _asked(store, duel))


@router.post(
    "/{duel_id}/operator",
    responses={
        **_ERRORS,
        409: {"model": ErrorPublic, "description": "the duel asks something else now"},
    },
)
def operate_duel(
    duel_id: str, body: DuelOperatorAction, request: Request, store: StoreDep
) -> DuelPromptPublic:
    """Answer what the duel asks now; the reply is what it asks next."""
    duel = store.duels.get(duel_id)
    asked = _asked(store, duel)
    pins = (body.pair, asked.pair), (body.policy, asked.policy)
    if body.action != asked.kind or any(given not in (None, now) for given, now in pins):
        given = _Asked(body.action, asked.status, body.pair, body.policy)
        raise StateError(
            f"duel {duel.id} asks {asked.describe()} now, not {given.describe()}; "
            f"GET /api/duels/{duel.id}/prompt says what it asks"
        )
    by = answered_by(body, request)
    if asked.kind == "preference":
        assert asked.pair is not None and body.preference is not None
        duel = store.duels.answer(duel.id, asked.pair, body.preference, by=by)
    else:
        assert asked.prompt is not None
        try:
            store.prompts.answer(asked.prompt.id, prompt_answer(asked.prompt.kind, body), by=by)
        except PromptClosed as exc:
            raise StateError(
                f"{asked.describe()} of duel {duel.id} is answered already or no longer "
                "asked; the first answer wins"
            ) from exc
    return _prompt_public(store, duel, _asked(store, duel))


@router.post(
    "/{duel_id}/estop",
    responses={
        **_ERRORS,
        409: {"model": ErrorPublic, "description": "the duel runs on no robot agent"},
        502: {"model": ErrorPublic, "description": "the robot agent cannot be reached"},
    },
)
def estop_duel(duel_id: str, store: StoreDep, body: EStop | None = None) -> DuelEStopPublic:
    """Latch the e-stop of the duel's robot agent: it holds and refuses commands (the
    running episode ends; the next starts once the operator confirms its reset)."""
    duel = store.duels.get(duel_id)
    address = store.get_job(duel.job_ids[0]).plan.robot
    if not address:
        raise StateError(
            f"duel {duel.id} runs on no robot agent (a simulated stand-in): stop the running "
            "policy with the stop answer"
        )
    status = client.estop(address, reason="e-stop from the duel" if body is None else body.reason)
    return DuelEStopPublic(estopped=status.estopped, reason=status.estop_reason)
