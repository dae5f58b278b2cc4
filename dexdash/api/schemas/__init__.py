"""What the HTTP API takes and returns: one pydantic model per direction (Create / Public),
by resource: `jobs` (requests, jobs, episodes, artifacts, events), `observations` (what an
episode's policy sees), `operator` (prompts and answers), `system` (health, tasks,
checkpoints, comparisons, the viewer, errors).
"""

# Each resource module's `__all__` is its public names; the package re-exports them all, so a
# new model is named once, in its module.
from dexdash.api.schemas import jobs, observations, operator, system
from dexdash.api.schemas.jobs import *  # noqa: F403
from dexdash.api.schemas.observations import *  # noqa: F403
from dexdash.api.schemas.operator import *  # noqa: F403
from dexdash.api.schemas.system import *  # noqa: F403

__all__ = [*jobs.__all__, *observations.__all__, *operator.__all__, *system.__all__]
