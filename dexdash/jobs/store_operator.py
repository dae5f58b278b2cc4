"""The server's `Operator`: every question of a real-robot episode is a prompt in the store.

A worker running a real-robot job asks through `StoreOperator`; the operator answers over
HTTP (`POST /api/jobs/{id}/operator`, the dashboard's buttons, `dexdash label`), from any
machine, and the first answer wins (the store records who answered and when). While it
waits the worker keeps calling `check()` (the job's cancel flag, the pool's stop), so a
cancelled job or a stopping server never leaves a worker stuck on a question.

- `confirm_ready(k)`: a `ready` prompt for episode k; once answered, a `stop` prompt is
  offered for the episode's whole run;
- `should_stop()`: whether that `stop` prompt has been answered (one indexed read per step);
- `label_success(k)`: the `stop` offer is withdrawn, a `label` prompt asks for the verdict
  (answer `{"success": bool}`, with the label's `tags`, `progress` and `note` when given:
  `label_details`); when the job is cancelled meanwhile, no label comes (None):
  the episode is kept, unlabelled;
- `confirm_env_mismatch(expected, got)`: a job-wide `confirm` prompt (answer
  `{"proceed": bool}`).

A prompt the worker stops waiting for at a shutdown stays as it is: a pending prompt is
taken up again by the worker that re-runs the episode, so an answer given meanwhile counts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from dexdash.jobs.episode_runner import EpisodeCancelled
from dexdash.jobs.labels import LabelDetails
from dexdash.jobs.records import PromptRow
from dexdash.jobs.store import Store

__all__ = ["DEFAULT_POLL_S", "StoreOperator", "answer_details", "answer_value"]

DEFAULT_POLL_S = 0.1


def _nothing() -> None:
    return None


def answer_value(prompt: PromptRow) -> bool:
    """The yes/no an answered prompt carries (`ready` and `stop` answers are always yes)."""
    answer: Any = prompt.answer
    if prompt.kind in ("ready", "stop"):
        return True
    key = "success" if prompt.kind == "label" else "proceed"
    if isinstance(answer, dict) and isinstance(answer.get(key), bool):
        return answer[key]
    raise ValueError(f"prompt {prompt.id} ({prompt.kind}) holds no {key!r} answer: {answer!r}")


def answer_details(prompt: PromptRow) -> LabelDetails:
    """The tags, progress and note a `label` prompt's answer carries (none: empty)."""
    answer = prompt.answer if isinstance(prompt.answer, dict) else {}
    return LabelDetails.check(
        tags=answer.get("tags"), progress=answer.get("progress"), note=answer.get("note")
    )


class StoreOperator:
    """Answers `dexdash.rollout.operator.Operator`'s questions from the store's prompts of
    job `job_id`. `check()` is called between polls and may raise to stop waiting."""

    def __init__(
        self,
        store: Store,
        job_id: str,
        *,
        check: Callable[[], None] = _nothing,
        poll_s: float = DEFAULT_POLL_S,
    ) -> None:
        self.store = store
        self.job_id = job_id
        self._check = check
        self._poll_s = float(poll_s)
        self._stop_prompt: int | None = None
        self.labelled_by: str | None = None  # who gave the last label
        self.label_details = LabelDetails()  # what else the last label said

    def _ask(self, kind: str, episode_index: int | None) -> PromptRow:
        prompt = self.store.prompts.open(self.job_id, kind, episode_index)
        while True:
            self._check()
            answered = self.store.prompts.wait_for_answer(prompt.id, self._poll_s, self._poll_s / 2)
            if answered is not None and answered.answered_at is not None:
                return answered
            if answered is not None:  # withdrawn (the job ended): ask the check why
                self._check()
                prompt = self.store.prompts.open(self.job_id, kind, episode_index)

    def confirm_ready(self, index: int) -> bool:
        self._ask("ready", index)
        self._stop_prompt = self.store.prompts.open(self.job_id, "stop", index).id
        return True

    def should_stop(self) -> bool:
        if self._stop_prompt is None:
            return False
        return self.store.prompts.get(self._stop_prompt).answered_at is not None

    def label_success(self, index: int) -> bool | None:
        if self._stop_prompt is not None:
            self.store.prompts.withdraw(self._stop_prompt)
            self._stop_prompt = None
        self.labelled_by, self.label_details = None, LabelDetails()
        try:
            prompt = self._ask("label", index)
        except EpisodeCancelled:  # the episode has run: its trajectory is kept, unlabelled
            return None
        self.labelled_by, self.label_details = prompt.answered_by, answer_details(prompt)
        return answer_value(prompt)

    def confirm_env_mismatch(self, expected: str, got: str) -> bool:
        """Asked once per job: an answer already recorded (by an earlier worker, before a
        restart) stands."""
        for prompt in reversed(self.store.prompts.of_job(self.job_id)):
            if prompt.kind == "confirm" and prompt.answered_at is not None:
                return answer_value(prompt)
        return answer_value(self._ask("confirm", None))
