"""Jobs: the durable store of jobs, episodes and operator prompts (`Store`), its rows and
errors, and the supervised pools of workers that run the episodes
(`dexdash.jobs.supervisor`): the server's (`dexdash.jobs.local_pool`,
`dexdash.jobs.ray_pool`) and `dexdash eval --workers N`'s (`dexdash.jobs.eval_pool`)."""

from dexdash.jobs import errors
from dexdash.jobs.db import SCHEMA_VERSION
from dexdash.jobs.errors import *  # noqa: F403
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
