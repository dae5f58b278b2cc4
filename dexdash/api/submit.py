"""Turn a `JobCreate` into a stored job: validate it as `dexdash eval` would, plan it once.

The flags are `dexdash.spec.EvalSpec`'s (a bad one is a `SpecError` naming it). What the job
names is judged by the server's access policy first (`dexdash.api.access`: its files, URLs
and robot agents), before anything is read, fetched or connected to. The agent is read,
not loaded (`dexdash.policy.read_agent_info`: a checkpoint's metadata and config, without
torch and without building its network; a missing or unsafe checkpoint is refused here, not
in a worker), and `dexdash.rollout.plan.plan_run` resolves the run: the env, the horizon,
the base seed (drawn when none is given), a real robot's env mismatch. The store then gets
the job (the request beside the plan, `RunPlan.to_json()`) and its episodes in one
transaction; nothing is written before all of it passed. The workers run that plan.

On a server (`submit_job`), the slow steps (downloading a URL agent, asking the robot agent
whether it is up) run in the `Resolver`'s threads, bounded in time; the rest runs in the
request thread pool, and no request waits on another's download.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from starlette.concurrency import run_in_threadpool

from dexdash.api.access import ServerAccess
from dexdash.api.limits import JobLimits
from dexdash.api.resolver import Resolver
from dexdash.api.schemas import JobCreate
from dexdash.api.settings import Settings
from dexdash.api.uploads import resolve_upload
from dexdash.errors import CheckpointError, DatasetError, SpecError, UnknownNameError
from dexdash.jobs import JobRow
from dexdash.jobs.records import NewJob, new_job
from dexdash.jobs.store import Store
from dexdash.policy.agents.ref import AgentRef
from dexdash.rollout.plan import RunPlan, plan_run
from dexdash.stats.pairing import runs_pair

__all__ = ["PreparedJob", "fetch_agent", "prepare_job", "resolve_job", "submit_job"]

ROBOT_CHECK_S = 3.0  # how long a submit waits for the robot agent to answer
READ_TIMEOUT_S = 10.0  # a download's connect and each read, at most
DEFAULT_LIMITS = JobLimits()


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

    def new_job(self) -> NewJob:
        """The job, checked for the store (`Store.create_job`, a group's `create`)."""
        seeds = self.seeds
        return new_job(
            self.spec,
            n_episodes=len(seeds),
            seeds=seeds,
            priority=self.priority,
            workers=self.workers,
            real=self.plan.real,
        )


def _check_robot(address: str) -> None:
    """A robot job is refused at once when its agent cannot be reached."""
    from dexdash.robot import RobotError, status

    try:
        status(address, timeout_s=ROBOT_CHECK_S)
    except RobotError as exc:
        raise SpecError(f"--robot {address}: {exc}") from None


def _parse(agent: str) -> AgentRef:
    try:
        return AgentRef.parse(agent)
    except CheckpointError as exc:
        raise SpecError(f"--agent {agent!r}: {exc}") from None


def fetch_agent(ref: AgentRef, settings: Settings) -> None:
    """Bring a URL or `hf://` agent (as its Hub URL) into the download cache as this server
    allows: only from allowed addresses, redirects checked again, at most
    `max_download_bytes`, within `resolve_timeout_s`, and cached only once it reads as a
    checkpoint. Workers read that copy. Other agents need no fetching."""
    from dexdash.policy.agents import download
    from dexdash.policy.checkpoint.file import read_checkpoint

    access = settings.access
    access.check_agent(ref)
    if ref.kind not in ("url", "hf"):
        return
    url = ref.target if ref.kind == "url" else download.hf_url(ref.target)

    def validate(path: Path) -> None:
        try:
            read_checkpoint(path)
        except CheckpointError as exc:  # named by the agent, not the cache's temp file
            raise CheckpointError(ref.target, exc.message) from None

    download.download(
        url,
        progress=False,
        timeout_s=min(READ_TIMEOUT_S, settings.resolve_timeout_s),
        deadline_s=settings.resolve_timeout_s,
        max_bytes=settings.max_download_bytes,
        opener=access.opener(),
        validate=validate,
        headers=download.hf_headers() if ref.kind == "hf" else None,
    )


def prepare_job(
    body: JobCreate,
    *,
    limits: JobLimits = DEFAULT_LIMITS,
    checkpoints_dir: Path | None = None,
    access: ServerAccess | None = None,
    check_robot: bool = True,
) -> PreparedJob:
    """Validate and plan `body` within `limits` (raises `SpecError` naming the flag at
    fault, or `AccessRefused` for what `access` does not allow). An agent `upload:<id>` is the
    checkpoint uploaded to `checkpoints_dir` under that id. `check_robot`: ask a robot job's
    agent whether it is up (a server does that in its resolver, `submit_job`)."""
    from dexdash.policy.agents.loader import read_agent_info

    ref = _parse(body.agent)
    if access is not None:
        access.check_agent(ref)
    agent = body.agent
    if checkpoints_dir is not None and ref.kind == "upload":
        agent = resolve_upload(checkpoints_dir, ref)
    spec = body.eval_spec(agent)
    if access is not None:
        if spec.robot is not None:
            access.check_robot(spec.robot, flag="robot")
        if spec.env_kwargs.get("robot") is not None:
            access.check_robot(str(spec.env_kwargs["robot"]), flag="env_kwargs.robot")
    if spec.n_rollouts > limits.max_episodes_per_job:  # before reading the agent: cheap to refuse
        limits.check_count(spec.n_rollouts)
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
    limits.check(plan)
    if check_robot and spec.robot is not None:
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


def _versus_job(store: Store, body: JobCreate) -> JobRow | None:
    """The job an `early_stop: {"versus": ID}` rule compares with (a bad rule or an unknown
    id is a SpecError naming early_stop)."""
    if body.early_stop is None:
        return None
    from dexdash.jobs import UnknownJobError
    from dexdash.stats.early_stop import EarlyStop

    rule = EarlyStop.parse(body.early_stop, flag="early_stop")
    if rule.versus is None:
        return None
    try:
        return store.get_job(rule.versus)
    except UnknownJobError as exc:
        raise SpecError(f"early_stop.versus: {exc}") from None


def _check_pairs(versus: JobRow, job: PreparedJob) -> None:
    """A versus rule pairs episode i of both jobs (`runs_pair`: the same task from the same
    base seed)."""
    theirs, mine = versus.plan, job.plan
    if not runs_pair(theirs, mine):
        raise SpecError(
            f"early_stop.versus: job {versus.id!r} ran {theirs.task} from base seed "
            f"{theirs.seed}, this job runs {mine.task} from base seed {mine.seed}; a versus "
            "rule pairs episode i of both jobs, so both need the same task and seed (leave "
            "seed out to take the other job's)"
        )


async def resolve_job(
    store: Store, body: JobCreate, *, settings: Settings, resolver: Resolver
) -> PreparedJob:
    """Validate and plan `body` as this server allows (downloads and the robot check in
    `resolver`), without storing anything."""
    versus = _versus_job(store, body)
    if versus is not None and body.seed is None:  # the pairs need the other job's seeds
        body = body.model_copy(update={"seed": versus.plan.seed})
    ref = _parse(body.agent)
    if ref.kind in ("url", "hf"):
        settings.access.check_agent(ref)  # refused before a thread is taken
        await resolver.run(f"fetching {body.agent!r}", lambda: fetch_agent(ref, settings))
    job = await run_in_threadpool(
        prepare_job,
        body,
        limits=settings.limits,
        checkpoints_dir=settings.checkpoints_dir,
        access=settings.access,
        check_robot=False,
    )
    if versus is not None:
        _check_pairs(versus, job)
    robot = job.plan.robot
    if robot is not None:
        await resolver.run(f"the robot agent at {robot}", lambda: _check_robot(robot))
    return job


async def submit_job(
    store: Store, body: JobCreate, *, settings: Settings, resolver: Resolver
) -> JobRow:
    """Validate `body` as this server allows and store it as a queued job; downloads and
    the robot check run in `resolver`."""
    job = await resolve_job(store, body, settings=settings, resolver=resolver)
    return await run_in_threadpool(store.create_job, job.new_job())
