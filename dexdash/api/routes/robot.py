"""`/api/jobs/{id}/robot` and `/api/jobs/{id}/estop`: the robot agent of a real-robot job.

A job that runs on a `dexdash robot-agent` (its spec's `robot`) can be stopped at once:
`POST /api/jobs/{id}/estop` latches the agent's e-stop (the robot holds; it refuses every
command, so the running episode ends as an exception, recorded) and the dashboard's E-STOP
button calls it. The next episode starts only after the operator confirms it, which also
releases the latch; `POST /api/jobs/{id}/estop/release` releases it without one. This is a
software stop on top of the hardware's own e-stop, not a replacement for it.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from dexdash.api.deps import StoreDep
from dexdash.api.schemas import ErrorPublic
from dexdash.jobs import StateError
from dexdash.jobs.store import Store

if TYPE_CHECKING:
    from dexdash.robot.client import AgentStatus

router = APIRouter(prefix="/jobs", tags=["robot"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorPublic, "description": "no such job"},
    409: {"model": ErrorPublic, "description": "the job runs on no robot agent"},
    502: {"model": ErrorPublic, "description": "the robot agent cannot be reached"},
}


class EStop(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reason: str = Field("e-stop from the dashboard", min_length=1, max_length=200)


class RobotPublic(BaseModel):
    """The robot agent's state: driver, task, control rate, action deadline, e-stop."""

    address: str
    driver: str
    task: str
    hz: float
    deadline_s: float
    estopped: bool
    estop_reason: str | None
    controller: str | None
    steps: int
    episodes: int


def _address(store: Store, job_id: str) -> str:
    job = store.get_job(job_id)
    address = job.plan.robot
    if not address:
        raise StateError(
            f"job {job.id} runs on no robot agent (its spec has no robot); a simulated "
            "real-robot stand-in is stopped with the operator's stop, or cancelled"
        )
    return address


def _public(address: str, status: AgentStatus) -> RobotPublic:
    return RobotPublic(address=address, **asdict(status))


@router.get("/{job_id}/robot", responses=_ERRORS)
def robot_status(job_id: str, store: StoreDep) -> RobotPublic:
    """The job's robot agent now (it answers on a monitor connection of its own)."""
    from dexdash.robot import status

    address = _address(store, job_id)
    return _public(address, status(address))


@router.post("/{job_id}/estop", responses=_ERRORS)
def estop(job_id: str, store: StoreDep, body: EStop | None = None) -> RobotPublic:
    """Latch the e-stop of the job's robot: it holds position and refuses commands."""
    from dexdash.robot import estop as latch

    address = _address(store, job_id)
    reason = "e-stop from the dashboard" if body is None else body.reason
    return _public(address, latch(address, reason=reason))


@router.post("/{job_id}/estop/release", responses=_ERRORS)
def release(job_id: str, store: StoreDep) -> RobotPublic:
    """Release the latched e-stop (the robot keeps holding until the next command)."""
    from dexdash.robot import release as unlatch

    address = _address(store, job_id)
    return _public(address, unlatch(address))
