"""`/api/jobs/{id}/robot` and `/api/jobs/{id}/estop`: the robot agent of a real-robot job.

A job that runs on a `dexdash robot-agent` (its spec's `robot`) can be stopped at once:
`POST /api/jobs/{id}/estop` latches the agent's e-stop (the robot holds; it refuses every
command, so the running episode ends as an exception, recorded) and the dashboard's E-STOP
button calls it. The next episode starts only after the operator confirms it, which also
releases the latch; `POST /api/jobs/{id}/estop/release` releases it without one. This is a
software stop on top of the hardware's own e-stop, not a replacement for it.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from dexdash.api.deps import StoreDep
from dexdash.api.schemas import ErrorPublic
from dexdash.jobs import StateError
from dexdash.jobs.store import Store
from dexdash.robot import client
from dexdash.robot.client import AgentStatus  # the response: the agent's status reply

router = APIRouter(prefix="/jobs", tags=["robot"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such job"},
    409: {"model": ErrorPublic, "description": "the job runs on no robot agent"},
    502: {"model": ErrorPublic, "description": "the robot agent cannot be reached"},
}


class EStop(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reason: str = Field("e-stop from the dashboard", min_length=1, max_length=200)


def _address(store: Store, job_id: str) -> str:
    job = store.get_job(job_id)
    address = job.plan.robot
    if not address:
        raise StateError(
            f"job {job.id} runs on no robot agent (its spec has no robot); a simulated "
            "real-robot stand-in is stopped with the operator's stop, or cancelled"
        )
    return address


@router.get("/{job_id}/robot", responses=_ERRORS)
def robot_status(job_id: str, store: StoreDep) -> AgentStatus:
    """The job's robot agent now (it answers on a monitor connection of its own)."""
    return client.status(_address(store, job_id))


@router.post("/{job_id}/estop", responses=_ERRORS)
def estop(job_id: str, store: StoreDep, body: EStop | None = None) -> AgentStatus:
    """Latch the e-stop of the job's robot: it holds position and refuses commands."""
    reason = "e-stop from the dashboard" if body is None else body.reason
    return client.estop(_address(store, job_id), reason=reason)


@router.post("/{job_id}/estop/release", responses=_ERRORS)
def release(job_id: str, store: StoreDep) -> AgentStatus:
    """Release the latched e-stop (the robot keeps holding until the next command)."""
    return client.release(_address(store, job_id))
