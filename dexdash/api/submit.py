"""Turn a `JobCreate` into a stored job: validate it as `dexdash eval` would, resolve it.

The rules are `dexdash.spec.EvalSpec`'s (a bad flag is a `SpecError` naming it); then the
agent is loaded with the safe loader (a missing or unsafe checkpoint is refused here, not
in a worker), `dp_eval_steps` is checked against it, and what the workers need is fixed
once: the env's `env_args` (the checkpoint's env, `env` and `env_kwargs` applied), the
horizon and the base seed (drawn when none is given), and for a real-robot job whose
`env` is not the checkpoint's, the mismatch the operator confirms before the first
episode. Nothing is written before all of it passed; the store then gets the job and its
episodes in one transaction.
"""

from __future__ import annotations

import inspect
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.api.schemas import JobCreate
from dexdash.api.uploads import resolve_upload
from dexdash.errors import CheckpointError, DatasetError, SpecError, UnknownNameError
from dexdash.jobs.store import JobRow, Store
from dexdash.jobs.worker import JobSetup, load_agent
from dexdash.seeding import derive_seed
from dexdash.spec import EvalSpec

__all__ = ["PreparedJob", "prepare_job", "submit_job"]

ROBOT_CHECK_S = 3.0  # how long a submit waits for the robot agent to answer


@dataclass(frozen=True)
class PreparedJob:
    """A validated job, ready for `Store.create_job`."""

    spec: dict[str, Any]
    seeds: tuple[int, ...]
    priority: int
    workers: int | None
    real: bool = False


def _eval_spec(body: JobCreate, agent: str) -> EvalSpec:
    return EvalSpec(
        agent=agent,
        n_rollouts=body.n_rollouts,
        horizon=body.horizon,
        env=body.env,
        env_kwargs=body.env_kwargs,
        video_skip=body.video_skip,
        camera_names=tuple(body.camera_names),
        camera_height=body.camera_height,
        camera_width=body.camera_width,
        dataset_obs=body.dataset_obs,
        seed=body.seed,
        dp_eval_steps=body.dp_eval_steps,
        workers=1 if body.workers is None else body.workers,
        fps=body.fps,
        # The server writes one video per episode; this makes EvalSpec check the frame size.
        per_episode_video=Path("videos") if body.video else None,
        robot=body.robot,
    )


def _load(spec: EvalSpec) -> tuple[Any, Any]:
    try:
        return load_agent(spec.agent)
    except (CheckpointError, DatasetError, UnknownNameError) as exc:
        raise SpecError(f"--agent {spec.agent!r}: {exc}") from exc


def _check_dp_eval_steps(spec: EvalSpec, info: Any) -> None:
    spec.check_agent(info)
    if spec.dp_eval_steps is not None:
        try:
            load_agent(spec.agent, dp_eval_steps=spec.dp_eval_steps)
        except (CheckpointError, ValueError) as exc:
            raise SpecError(f"--dp_eval_steps {spec.dp_eval_steps}: {exc}") from exc


def _env_args(spec: EvalSpec, info: Any) -> dict[str, Any]:
    from dexdash.rollout.evaluate import resolve_env_args

    env_args = resolve_env_args(spec, info)
    kwargs = dict(env_args["env_kwargs"])
    if "robot" in kwargs:  # the env is the robot agent's (dexdash.robot.RealBimanualEnv)
        from dexdash.robot.real_env import RealBimanualEnv as env_class
    else:
        from dexdash.sim.bimanual_env import BimanualEnv as env_class
    try:
        inspect.signature(env_class).bind(task=env_args["env_name"], **kwargs)
    except TypeError as exc:
        allowed = [p for p in inspect.signature(env_class).parameters if p != "task"]
        raise SpecError(f"--env_kwargs: {exc}; the env takes: {', '.join(allowed)}") from None
    return env_args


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
    """Validate and resolve `body` (raises `SpecError` naming the flag at fault). An agent
    `upload:<id>` is the checkpoint uploaded to `checkpoints_dir` under that id."""
    agent = body.agent
    if checkpoints_dir is not None:
        agent = resolve_upload(checkpoints_dir, agent)
    spec = _eval_spec(body, agent)
    if spec.n_rollouts > max_episodes:
        raise SpecError(
            f"--n_rollouts must be <= {max_episodes} on this server; got {spec.n_rollouts}"
        )
    policy, info = _load(spec)
    _check_dp_eval_steps(spec, info)
    demos = getattr(policy, "demo_names", None)
    if demos is not None and spec.n_rollouts > len(demos):
        raise SpecError(
            f"--n_rollouts {spec.n_rollouts}: agent {spec.agent!r} replays one demo per "
            f"episode and its dataset holds {len(demos)}"
        )
    env_args = _env_args(spec, info)
    if spec.robot is not None:
        _check_robot(spec.robot)
    env_mismatch = None
    trained = None if info.env_metadata is None else info.env_metadata["env_name"]
    real = bool(env_args["env_kwargs"].get("real"))
    if real and spec.env is not None and trained not in (None, spec.env):
        env_mismatch = (spec.env, trained)
    if real and body.workers not in (None, 1):
        raise SpecError(
            f"--workers {body.workers}: a real-robot job holds the one robot and runs one "
            "episode at a time; leave workers out (or 1)"
        )
    from dexdash.sim.scene import TASK_TYPES

    horizon = spec.horizon or info.horizon or TASK_TYPES[env_args["env_name"]].default_horizon
    seed = spec.seed if spec.seed is not None else secrets.randbits(31)
    setup = JobSetup(
        agent=spec.agent,
        env_args=env_args,
        horizon=int(horizon),
        seed=seed,
        dp_eval_steps=spec.dp_eval_steps,
        video=body.video,
        camera_names=spec.camera_names,
        camera_height=spec.camera_height,
        camera_width=spec.camera_width,
        video_skip=spec.video_skip,
        fps=spec.fps,
        dataset_obs=spec.dataset_obs,
        env_mismatch=env_mismatch,
    )
    stored = {
        **body.model_dump(mode="json"),
        **setup.to_spec(),
        "algo_name": info.algo_name,
        "agent_name": body.agent,  # what was asked (`agent` is what the workers load)
    }
    return PreparedJob(
        spec=stored,
        seeds=tuple(derive_seed(seed, i) for i in range(spec.n_rollouts)),
        priority=body.priority,
        workers=body.workers,
        real=real,
    )


def submit_job(
    store: Store, body: JobCreate, *, max_episodes: int, checkpoints_dir: Path | None = None
) -> JobRow:
    """Validate `body` and store it as a queued job."""
    job = prepare_job(body, max_episodes=max_episodes, checkpoints_dir=checkpoints_dir)
    return store.create_job(
        job.spec,
        n_episodes=len(job.seeds),
        seeds=job.seeds,
        priority=job.priority,
        workers=job.workers,
        real=job.real,
    )
