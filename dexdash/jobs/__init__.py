"""Jobs: the durable store of jobs, episodes and operator prompts (`Store`), its rows and
errors, and the supervised pools of workers that run the episodes
(`dexdash.jobs.supervisor`): the server's (`dexdash.jobs.local_pool`,
`dexdash.jobs.ray_pool`) and `dexdash eval --workers N`'s (`dexdash.jobs.eval_pool`).

The store's names are imported on first use, so that a `dexdash eval --workers` process,
which runs the worker loop without a store, does not import it."""

from __future__ import annotations

from typing import TYPE_CHECKING

from dexdash._lazy import lazy_exports
from dexdash.jobs import errors
from dexdash.jobs.errors import *  # noqa: F403

if TYPE_CHECKING:
    from dexdash.jobs.db import SCHEMA_VERSION
    from dexdash.jobs.records import (
        BLOCKING_PROMPT_KINDS,
        EPISODE_STATUSES,
        JOB_ACTIVE,
        JOB_FINAL,
        JOB_STATUSES,
        LABEL_SOURCES,
        PROMPT_KINDS,
        EpisodeRow,
        JobProgress,
        JobRow,
        LabelChange,
        PromptRow,
        stats_to_json,
    )
    from dexdash.jobs.store import Store

__all__ = [
    *errors.__all__,  # the store's errors, as their module names them
    "BLOCKING_PROMPT_KINDS",
    "EPISODE_STATUSES",
    "JOB_ACTIVE",
    "JOB_FINAL",
    "JOB_STATUSES",
    "LABEL_SOURCES",
    "PROMPT_KINDS",
    "SCHEMA_VERSION",
    "EpisodeRow",
    "JobProgress",
    "JobRow",
    "LabelChange",
    "PromptRow",
    "Store",
    "stats_to_json",
]

# Where the store's names live: the records module, but for these.
_HOMES = {"SCHEMA_VERSION": "dexdash.jobs.db", "Store": "dexdash.jobs.store"}
__getattr__, __dir__ = lazy_exports(
    __name__,
    {n: _HOMES.get(n, "dexdash.jobs.records") for n in __all__ if n not in errors.__all__},
)
