"""Turn a `JobCreate` into a stored job: validate it as `dexdash eval` would, plan it once.

The flags are `dexdash.spec.EvalSpec`'s (a bad one is a `SpecError` naming it). The agent is
read, not loaded (`dexdash.policy.read_agent_info`: a checkpoint's metadata and config,
without torch and without building its network; a missing or unsafe checkpoint is refused
here, not in a worker), and `dexdash.rollout.plan.plan_run` resolves the run: the env, the
horizon, the base seed (drawn when none is given), a real robot's env mismatch. The store
then gets the job (the request beside the plan, `RunPlan.to_json()`) and its episodes in
one transaction; nothing is written before all of it passed. The workers run that plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.api.schemas import JobCreate
from dexdash.api.uploads import resolve_upload
from dexdash.errors import CheckpointError, DatasetError, SpecError, UnknownNameError
from dexdash.jobs import JobRow
from dexdash.jobs.store import Store
from dexdash.policy.agent_ref import AgentRef
from dexdash.rollout.plan import RunPlan, plan_run

__all__ = ["PreparedJob", "prepare_job", "submit_job"]

ROBOT_CHECK_S = 3.0  # how long a submit waits for the robot agent to answer


@dataclass(frozen=True)
class PreparedJob:
    """A validated job, ready for `Store.create_job`."""

    spec: dict[str, Any]
    plan: RunPlan
    priority: int
    workers: int | None

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(self.plan.episode_seed(i) for i in range(self.plan.n_rollouts))


def _check_robot(address: str) -> None:
    """A robot job is refused at once when its agent cannot be reached."""
    from dexdash.robot import RobotError, status

    try:
        status(address, timeout_s=ROBOT_CHECK_S)
    except RobotError as exc:
        raise SpecError(f"--robot {address}: {exc}") from None


def prepare_job(
    body: JobCreate, *, max_episodes: int, checkpoints_dir: Path | None = None
) -> PreparedJob:
    """Validate and plan `body` (raises `SpecError` naming the flag at fault). An agent
    `upload:<id>` is the checkpoint uploaded to `checkpoints_dir` under that id."""
    from dexdash.policy.loader import read_agent_info

    try:
        ref = AgentRef.parse(body.agent)
    except CheckpointError as exc:
        raise SpecError(f"--agent {body.agent!r}: {exc}") from None
    agent = body.agent
    if checkpoints_dir is not None and ref.kind == "upload":
        agent = resolve_upload(checkpoints_dir, ref)
    spec = body.eval_spec(agent)
    if spec.n_rollouts > max_episodes:
        raise SpecError(
            f"--n_rollouts must be <= {max_episodes} on this server; got {spec.n_rollouts}"
        )
    try:
        info = read_agent_info(agent)
    except (CheckpointError, DatasetError, UnknownNameError) as exc:
        raise SpecError(f"--agent {body.agent!r}: {exc}") from exc
    if info.max_episodes is not None and spec.n_rollouts > info.max_episodes:
        raise SpecError(
            f"--n_rollouts {spec.n_rollouts}: agent {body.agent!r} replays one demo per "
            f"episode and its dataset holds {info.max_episodes}"
        )
    plan = plan_run(spec, info, agent_name=body.agent, episode_files=True)
    if spec.robot is not None:
        _check_robot(spec.robot)
    if plan.real and body.workers not in (None, 1):
        raise SpecError(
            f"--workers {body.workers}: a real-robot job holds the one robot and runs one "
            "episode at a time; leave workers out (or 1)"
        )
    return PreparedJob(
        spec={**body.model_dump(mode="json"), **plan.to_json()},
        plan=plan,
        priority=body.priority,
        workers=body.workers,
    )


def submit_job(
    store: Store, body: JobCreate, *, max_episodes: int, checkpoints_dir: Path | None = None
) -> JobRow:
    """Validate `body` and store it as a queued job."""
    job = prepare_job(body, max_episodes=max_episodes, checkpoints_dir=checkpoints_dir)
    seeds = job.seeds
    return store.create_job(
        job.spec,
        n_episodes=len(seeds),
        seeds=seeds,
        priority=job.priority,
        workers=job.workers,
        real=job.plan.real,
    )
