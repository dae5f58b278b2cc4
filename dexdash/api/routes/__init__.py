"""The API's routers, one per resource, assembled under `/api`."""

from fastapi import APIRouter, Depends

from dexdash.api.blinding import hide_blind_jobs
from dexdash.api.routes import (
    checkpoints,
    compare,
    duel_operator,
    duels,
    events,
    exports,
    jobs,
    leaderboard,
    observations,
    operator,
    reports,
    robot,
    robustness,
    sweeps,
    system,
    viewer,
)

__all__ = ["api_router"]

# No route shows a job of a duel that runs blind at a robot (`dexdash.api.blinding`).
api_router = APIRouter(prefix="/api", dependencies=[Depends(hide_blind_jobs)])
api_router.include_router(system.router)
api_router.include_router(jobs.router)
api_router.include_router(exports.router)
api_router.include_router(observations.router)
api_router.include_router(operator.router)
api_router.include_router(robot.router)
api_router.include_router(checkpoints.router)
api_router.include_router(compare.router)
api_router.include_router(sweeps.router)
api_router.include_router(reports.router)
api_router.include_router(duels.router)
api_router.include_router(duel_operator.router)
api_router.include_router(robustness.router)
api_router.include_router(leaderboard.router)
api_router.include_router(viewer.router)
api_router.include_router(events.router)
