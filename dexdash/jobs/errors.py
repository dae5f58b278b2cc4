"""The job store's errors: what cannot be found, what a row's state does not allow, and
prompts answered (or withdrawn) before an answer arrived."""

from __future__ import annotations

from typing import TYPE_CHECKING

from dexdash.errors import DexdashError

if TYPE_CHECKING:
    from dexdash.jobs.records import PromptRow

__all__ = [
    "PromptAlreadyAnswered",
    "PromptClosed",
    "PromptWithdrawn",
    "SchemaVersionError",
    "StateError",
    "StoreError",
    "UnknownDuelError",
    "UnknownEpisodeError",
    "UnknownJobError",
    "UnknownPromptError",
    "UnknownRobustnessError",
    "UnknownSweepError",
]


class StoreError(DexdashError):
    """A store that cannot be opened or used (not a dexdash store, closed, ...)."""


class SchemaVersionError(StoreError, RuntimeError):
    """The file was written with a schema this dexdash does not read."""


class _NotFound(StoreError, KeyError):
    def __str__(self) -> str:  # KeyError's str() would quote the message
        return str(self.args[0])


class _UnknownId(_NotFound):
    """An id that names no row of its kind (`what`); the id is `id`."""

    what = "row"

    def __init__(self, id_: object) -> None:
        self.id = id_
        super().__init__(f"unknown {self.what} {id_!r}")


class UnknownJobError(_UnknownId):
    what = "job"


class UnknownEpisodeError(_NotFound):
    def __init__(self, job_id: str, index: object, n_episodes: int) -> None:
        self.job_id = job_id
        self.index = index
        super().__init__(
            f"job {job_id!r} has no episode {index!r}; its episodes are 0..{n_episodes - 1}"
        )


class UnknownSweepError(_UnknownId):
    what = "sweep"


class UnknownDuelError(_UnknownId):
    what = "duel"


class UnknownRobustnessError(_UnknownId):
    what = "robustness run"


class UnknownPromptError(_UnknownId):
    what = "prompt"


class StateError(StoreError, ValueError):
    """A change the row's current state does not allow (a final job, a stale claim, ...)."""


class PromptClosed(StoreError):
    """The prompt no longer takes answers; `prompt` is the row as recorded."""

    def __init__(self, prompt: PromptRow, message: str) -> None:
        self.prompt = prompt
        super().__init__(message)


class PromptAlreadyAnswered(PromptClosed):
    """Someone answered first: `prompt.answer` is the answer that counts."""

    def __init__(self, prompt: PromptRow) -> None:
        super().__init__(
            prompt,
            f"prompt {prompt.id} ({prompt.kind}) was already answered by {prompt.answered_by} "
            f"with {prompt.answer!r}; the first answer wins",
        )


class PromptWithdrawn(PromptClosed):
    """The episode that asked ended (or the job did) before anyone answered."""

    def __init__(self, prompt: PromptRow) -> None:
        super().__init__(
            prompt,
            f"prompt {prompt.id} ({prompt.kind}) was withdrawn: the episode or job that asked "
            "ended before it was answered",
        )
