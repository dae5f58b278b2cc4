"""`plan_run(spec, info) -> RunPlan`: a run's every setting, resolved and checked once.

`dexdash eval`, `dexdash.evaluate`, the server's submit and the workers all run a `RunPlan`:
the flags (`EvalSpec`) meet what the agent is (`CheckpointInfo`, read without building its
network) and are resolved into what every process that runs an episode needs:

- the env: the agent's `env_metadata`, `--env` replacing the task, `--env_kwargs` updating
  its kwargs, `--robot` adding the robot agent's address (`env_args`, checked against the
  env's constructor without building it);
- the horizon (`--horizon`, else the checkpoint's `experiment.rollout.horizon`, else the
  task's) and the base seed (drawn when none is given: episode `i` runs with
  `derive_seed(seed, i)`);
- whether it is a real robot, and for one whose `--env` is not the checkpoint's, the mismatch
  its operator confirms before the first episode;
- the frames to render (cameras, size, frame rate, every `video_skip` steps) and whether
  observations are recorded.

The server stores `plan.to_json()` as the job's spec (the request's fields beside it), and a
worker runs `RunPlan.from_json(spec)`: exactly what was validated.
"""

from __future__ import annotations

import secrets
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

from dexdash.errors import SpecError
from dexdash.perturbation import loop_transforms
from dexdash.policy.base import CheckpointInfo
from dexdash.rollout.timing import TimingModel
from dexdash.seeding import derive_seed
from dexdash.spec import EvalSpec
from dexdash.stats.early_stop import EarlyStop
from dexdash.transforms import Transform, transform_to_json, transforms_from_json

__all__ = ["JsonForm", "RunPlan", "VideoPlan", "plan_run", "resolve_env_args"]


@dataclass(frozen=True)
class VideoPlan:
    """The frames of a run's videos: every camera at `height` x `width`, side by side."""

    camera_names: tuple[str, ...]
    height: int
    width: int
    fps: float


@dataclass(frozen=True)
class JsonForm:
    """How a field of the plan reads in its JSON (a job's spec) when not as it is:
    `dump` gives the keys it writes from its value, `load` its value from those keys."""

    dump: Callable[[Any], dict[str, Any]]
    load: Callable[[Mapping[str, Any]], Any]


def _video_json(video: VideoPlan | None) -> dict[str, Any]:
    # A job's spec names the frames as the flags do (`camera_height`, ...), beside `video`.
    return {
        "video": video is not None,
        "camera_names": None if video is None else list(video.camera_names),
        "camera_height": None if video is None else video.height,
        "camera_width": None if video is None else video.width,
        "fps": None if video is None else video.fps,
    }


def _video_of(data: Mapping[str, Any]) -> VideoPlan | None:
    if not data.get("video"):
        return None
    return VideoPlan(
        camera_names=tuple(data["camera_names"]),
        height=int(data["camera_height"]),
        width=int(data["camera_width"]),
        fps=float(data["fps"]),
    )


def _renamed(key: str) -> JsonForm:
    """A field written under its flag's name `key` (where the plan's name says what the flag
    does)."""
    return JsonForm(dump=lambda value: {key: value}, load=lambda data: data.get(key, MISSING))


def _mismatch_of(data: Mapping[str, Any]) -> tuple[str, str] | None:
    mismatch = data.get("env_mismatch")
    return None if mismatch is None else (str(mismatch[0]), str(mismatch[1]))


def _early_stop_of(data: Mapping[str, Any]) -> EarlyStop | None:
    rule = data.get("early_stop")
    return None if rule is None else EarlyStop.parse(rule, flag="early_stop")


def _transforms_json(transforms: tuple[Transform, ...]) -> dict[str, Any]:
    return {"transforms": [transform_to_json(t) for t in transforms]}


def _transforms_of(data: Mapping[str, Any]) -> tuple[Transform, ...]:
    return transforms_from_json(data.get("transforms"))


def _timing_json(model: TimingModel | None) -> dict[str, Any]:
    return {"timing": None if model is None else model.as_json()}


def _timing_of(data: Mapping[str, Any]) -> TimingModel | None:
    model = data.get("timing")
    return None if model is None else TimingModel.parse(model)


@dataclass(frozen=True)
class RunPlan:
    """A validated run (see the module docstring).

    `agent` is what the workers load (an uploaded checkpoint resolved to its file);
    `agent_name` is the agent as it was asked for. `env_mismatch` is (the env asked for,
    the env the checkpoint was trained for) when a real-robot run's differ. `early_stop`
    is the rule that ends the run once its answer is known.
    """

    agent: str
    algo_name: str
    env_args: dict[str, Any]
    horizon: int
    seed: int
    n_rollouts: int
    agent_name: str = ""
    dp_eval_steps: int | None = None
    trust_checkpoint: bool = False
    real: bool = False
    env_mismatch: tuple[str, str] | None = field(
        default=None,
        metadata={
            "json": JsonForm(
                dump=lambda m: {"env_mismatch": None if m is None else list(m)},
                load=_mismatch_of,
            )
        },
    )
    video_skip: int = 5
    video: VideoPlan | None = field(
        default=None, metadata={"json": JsonForm(dump=_video_json, load=_video_of)}
    )
    record_obs: bool = field(default=False, metadata={"json": _renamed("dataset_obs")})
    batch_size: int = 1  # episodes a worker runs in lockstep
    device: str | None = None  # the policy's torch device (None: a GPU when there is one)
    policy_obs_map: dict[str, Any] | None = None  # a policy server's obs mapping (ObsMap)
    policy_action_horizon: int | None = None  # steps of a policy server's chunk to execute
    early_stop: EarlyStop | None = field(
        default=None,
        metadata={
            "json": JsonForm(
                dump=lambda rule: {"early_stop": None if rule is None else rule.as_json()},
                load=_early_stop_of,
            )
        },
    )
    # Observation / action transforms and env perturbations the episode loop applies.
    transforms: tuple[Transform, ...] = field(
        default=(), metadata={"json": JsonForm(dump=_transforms_json, load=_transforms_of)}
    )
    # What the policy's thinking costs in simulated time (None: the world waits for it).
    timing: TimingModel | None = field(
        default=None, metadata={"json": JsonForm(dump=_timing_json, load=_timing_of)}
    )

    def __post_init__(self) -> None:
        if not self.agent_name:
            object.__setattr__(self, "agent_name", self.agent)

    @property
    def task(self) -> str:
        return str(self.env_args["env_name"])

    @property
    def perturb(self) -> dict[str, Any]:
        """The run's perturbation factors, `{name: value}` (`dexdash.perturbation`): the env
        applies and records them all, the loop those of `transforms`."""
        return dict(self.env_args.get("env_kwargs", {}).get("perturb") or {})

    @property
    def robot(self) -> str | None:
        """The address of the robot agent the run drives, if any."""
        robot = self.env_args.get("env_kwargs", {}).get("robot")
        return None if robot is None else str(robot)

    def episode_seed(self, index: int) -> int:
        """The seed of episode `index` (the same whichever process runs it)."""
        return derive_seed(self.seed, index)

    def to_json(self) -> dict[str, Any]:
        """The plan as JSON: the keys of a server job's spec that the workers run (each
        field under its name, or as its `JsonForm` writes it)."""
        data: dict[str, Any] = {}
        for each in fields(self):
            value = getattr(self, each.name)
            form = each.metadata.get("json")
            data.update({each.name: value} if form is None else form.dump(value))
        return data

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunPlan:
        """The plan of `to_json()` (other keys, e.g. a job request's own, are ignored; a
        field left out takes its default)."""
        required = [each.name for each in fields(cls) if each.default is MISSING]
        missing = [name for name in required if name not in data]
        if missing:
            raise SpecError(
                f"the job's spec lacks {', '.join(missing)}; it was not written by this "
                "server's POST /api/jobs"
            )
        values: dict[str, Any] = {}
        for each in fields(cls):
            form = each.metadata.get("json")
            value = data.get(each.name, MISSING) if form is None else form.load(data)
            if value is not MISSING:
                values[each.name] = value
        return cls(**values)


# The look of an agent's recorded env whose kwargs predate `robot_visual`: the primitive
# robot it was recorded in (a vision policy trained there sees what it was trained on).
RECORDED_BEFORE_MESHES = {"robot_visual": "primitive"}


def resolve_env_args(spec: EvalSpec, info: CheckpointInfo) -> dict[str, Any]:
    """The env args of a run: the agent's `env_metadata` (kwargs recorded before the robot
    had meshes keep the primitive look), with `--env` replacing the task, `--env_kwargs`
    updating its kwargs and `--robot` adding the robot agent's address (a SpecError when no
    task is known)."""
    from dexdash.contract import DEXDASH_ENV_TYPE
    from dexdash.sim.tasks import task_names

    meta = info.env_metadata
    if not meta or not meta.get("env_name"):  # None, or {} as DexCap's fork saves it
        if spec.env is None:
            raise SpecError(
                f"--env: agent {info.source!r} does not say which env it acts in; give --env "
                f"(valid: {', '.join(task_names())})"
            )
        meta = {"env_name": spec.env, "type": DEXDASH_ENV_TYPE, "env_kwargs": {}}
        recorded: dict[str, Any] = {}
    else:
        recorded = {**RECORDED_BEFORE_MESHES, **(meta.get("env_kwargs") or {})}
    needs = _obs_env_kwargs(info)
    env_args = {
        "env_name": meta["env_name"] if spec.env is None else spec.env,
        "type": meta.get("type", DEXDASH_ENV_TYPE),
        "env_kwargs": {**recorded, **needs, **spec.env_kwargs},
    }
    _check_obs_env_kwargs(needs, env_args["env_kwargs"])
    if spec.perturb:  # the env applies its factors and records them all (its env_args)
        env_args["env_kwargs"]["perturb"] = dict(spec.perturb)
    if spec.robot is not None:  # the agent there is the env (dexdash.robot.RealBimanualEnv)
        env_args["env_kwargs"].update(robot=spec.robot, real=True)
    if env_args["env_name"] not in task_names():
        raise SpecError(
            f"--env: the agent's env {env_args['env_name']!r} is not a dexdash task; "
            f"valid: {', '.join(task_names())}"
        )
    return env_args


def _obs_env_kwargs(info: CheckpointInfo) -> dict[str, Any]:
    """What the env must render for the policy (its cameras, its cloud; nothing for a
    low-dim one); nothing is asked for an agent without a config (the expert, a replay)."""
    from dexdash.errors import CheckpointError
    from dexdash.policy.checkpoint.obs_spec import env_kwargs_for_obs

    if not info.config:
        return {}
    try:
        return env_kwargs_for_obs(info.config, info.shape_metadata, where=info.source)
    except CheckpointError as exc:
        raise SpecError(str(exc)) from None


def _check_obs_env_kwargs(needs: dict[str, Any], kwargs: dict[str, Any]) -> None:
    """SpecError where `--env_kwargs` takes away what the policy reads."""
    missing = [c for c in needs.get("camera_names") or () if c not in kwargs["camera_names"]]
    if missing:
        raise SpecError(
            f"--env_kwargs camera_names {kwargs['camera_names']}: the policy reads images of "
            f"{', '.join(missing)} too"
        )
    for name in ("camera_height", "camera_width"):
        if name in needs and kwargs.get(name) != needs[name]:
            raise SpecError(
                f"--env_kwargs {name} {kwargs.get(name)}: the policy reads "
                f"{needs['camera_height']}x{needs['camera_width']} images"
            )
    if needs.get("pointcloud") and not kwargs.get("pointcloud"):
        raise SpecError("--env_kwargs pointcloud false: the policy reads the point cloud")


def plan_run(
    spec: EvalSpec,
    info: CheckpointInfo,
    *,
    agent_name: str | None = None,
    episode_files: bool = False,
) -> RunPlan:
    """Resolve `spec` for the agent `info` describes (raises SpecError naming the flag).

    `agent_name` is how the agent was asked for, when `spec.agent` is its resolved form (a
    server's upload). `episode_files`: every episode's files are written (the server's
    layout), so `--dataset_obs` records observations without a `--dataset_path`.
    """
    from dexdash.env import check_env_args
    from dexdash.sim.tasks import task_type

    spec.check_agent(info)
    env_args = resolve_env_args(spec, info)
    check_env_args(env_args)
    kwargs = env_args["env_kwargs"]
    real = bool(kwargs.get("real")) or kwargs.get("robot") is not None
    if real and spec.perturb:
        raise SpecError(
            "--perturb changes the simulated world and the loop around it; a real robot's "
            "run takes none (drop --perturb)"
        )
    trained = None if info.env_metadata is None else info.env_metadata.get("env_name")
    mismatch = None
    if real and spec.env is not None and trained is not None and trained != spec.env:
        mismatch = (spec.env, str(trained))
    horizon = spec.horizon or info.horizon or task_type(env_args["env_name"]).default_horizon
    video = None
    if spec.writes_video:
        video = VideoPlan(
            camera_names=spec.camera_names,
            height=spec.camera_height,
            width=spec.camera_width,
            fps=spec.fps,
        )
    return RunPlan(
        agent=spec.agent,
        agent_name=agent_name or spec.agent,
        algo_name=info.algo_name,
        env_args=env_args,
        horizon=int(horizon),
        seed=spec.seed if spec.seed is not None else secrets.randbits(31),
        n_rollouts=spec.n_rollouts,
        dp_eval_steps=spec.dp_eval_steps,
        trust_checkpoint=spec.trust_checkpoint,
        real=real,
        env_mismatch=mismatch,
        video_skip=spec.video_skip,
        video=video,
        record_obs=spec.dataset_obs and (spec.dataset_path is not None or episode_files),
        batch_size=_batch_size(spec, info, real),
        device=spec.device,
        policy_obs_map=spec.policy_obs_map,
        policy_action_horizon=spec.policy_action_horizon,
        early_stop=spec.early_stop,
        timing=spec.timing,
        transforms=loop_transforms(spec.perturb),
    )


def _batch_size(spec: EvalSpec, info: CheckpointInfo, real: bool) -> int:
    """The episodes a worker runs at once: `--batch_size`, else one for an agent that gains
    nothing from batches (`info.batched`: the expert, a replay) or a real robot, else
    `DEFAULT_POLICY_BATCH_SIZE`; never more than the run's episodes."""
    from dexdash.spec import DEFAULT_POLICY_BATCH_SIZE

    if real:
        if (spec.batch_size or 1) > 1:
            raise SpecError(
                f"--batch_size {spec.batch_size}: a real robot runs one episode at a time"
            )
        return 1
    if spec.batch_size is not None:
        size = spec.batch_size
    elif not info.batched or spec.hz is not None:
        size = 1
    else:
        size = DEFAULT_POLICY_BATCH_SIZE
    return max(1, min(size, spec.n_rollouts))
