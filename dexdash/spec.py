"""`EvalSpec`: the flags of robomimic's `run_trained_agent.py` (and dexdash's) as one object.

Every field is typed and checked when the spec is built; a bad value raises `SpecError`
naming the option (by its command-line flag), what was wrong and what is allowed. Checks
that need the loaded agent (`--dp_eval_steps` only for diffusion policy) are
`spec.check_agent(info)`; checks of the output paths are `spec.check_outputs()`.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from dexdash.contract import CAMERAS
from dexdash.errors import SpecError
from dexdash.rollout.early_stop import EarlyStop
from dexdash.sim.options import MAX_CAMERA_SIZE, MAX_SEED

__all__ = ["DEFAULT_CAMERA_SIZE", "DEFAULT_N_ROLLOUTS", "EvalSpec"]

DEFAULT_N_ROLLOUTS = 27
DEFAULT_VIDEO_SKIP = 5
DEFAULT_FPS = 20.0
DEFAULT_CAMERA_SIZE = 512
DEFAULT_CAMERA_NAMES = ("agentview",)
DIFFUSION_POLICY = "diffusion_policy"

DEFAULT_VISER_PORT = 8080  # where `--render`'s viewer starts looking for a free port
# What any run can be at all (a server bounds runs further: `dexdash.api.limits`).
MAX_COUNT = 10**9  # episodes, steps, denoising steps, the video's frame stride
MAX_WORKERS = 1024
MAX_BATCH_SIZE = 1024
# `batch_size` left out: a network's episodes run in batches of this many per worker (the
# bundled demo's episodes per second peak about here on a CPU, BENCHMARKS.md "Batched
# evaluation"); the expert, a replay and a real robot run one at a time.
DEFAULT_POLICY_BATCH_SIZE = 16
MAX_FPS = 1000.0


def _flag(name: str) -> str:
    return f"--{name}"


def _int(
    name: str, value: Any, *, minimum: int, maximum: int, optional: bool = False
) -> int | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        allowed = f"an integer >= {minimum}" + (" or None" if optional else "")
        raise SpecError(f"{_flag(name)} must be {allowed}; got {value!r}")
    number = int(value)
    if number < minimum:
        raise SpecError(f"{_flag(name)} must be >= {minimum}; got {number}")
    if number > maximum:
        raise SpecError(f"{_flag(name)} must be <= {maximum}; got {number}")
    return number


def _positive_float(
    name: str, value: Any, *, maximum: float = math.inf, optional: bool = False
) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SpecError(f"{_flag(name)} must be a number > 0; got {value!r}")
    number = float(value)
    if not math.isfinite(number) or number <= 0:
        raise SpecError(f"{_flag(name)} must be a finite number > 0; got {value!r}")
    if number > maximum:
        raise SpecError(f"{_flag(name)} must be <= {maximum:g}; got {value!r}")
    return number


def _path(name: str, value: Any) -> Path | None:
    if value is None:
        return None
    if not isinstance(value, str | os.PathLike) or not os.fspath(value):
        raise SpecError(f"{_flag(name)} must be a non-empty path; got {value!r}")
    return Path(value)


def _bool(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise SpecError(f"{_flag(name)} is a switch (True or False); got {value!r}")
    return value


def json_object(flag: str, value: Any, *, example: str) -> Mapping[Any, Any]:
    """A flag's JSON object: a mapping as it is, or JSON text parsed (SpecError naming
    `flag`, with `example`, for anything else)."""
    if isinstance(value, str | bytes):
        try:
            value = json.loads(value)
        except ValueError as exc:
            raise SpecError(
                f"{flag} must be a JSON object, e.g. '{example}'; got {value!r} ({exc})"
            ) from None
    if not isinstance(value, Mapping):
        raise SpecError(
            f"{flag} must be a JSON object, e.g. '{example}'; got a {type(value).__name__}: "
            f"{value!r}"
        )
    return value


def _env_kwargs(value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    value = json_object("--env_kwargs", value, example='{"real": true}')
    bad = [k for k in value if not isinstance(k, str)]
    if bad:
        raise SpecError(f"--env_kwargs keys must be str; got {bad!r}")
    return dict(value)


def _cameras(value: Any) -> tuple[str, ...]:
    if isinstance(value, str):
        value = (value,)
    if not isinstance(value, Iterable):
        raise SpecError(f"--camera_names must be camera names; got {value!r}")
    names = tuple(value)
    if not names:
        raise SpecError(f"--camera_names needs at least one camera; valid: {', '.join(CAMERAS)}")
    unknown = [n for n in names if n not in CAMERAS]
    if unknown:
        raise SpecError(
            f"--camera_names: unknown camera(s) {', '.join(map(repr, unknown))}; "
            f"valid: {', '.join(CAMERAS)}"
        )
    return names


def parse_device(value: Any) -> str | None:
    """`--device`: None / "auto" (a GPU when there is one), "cpu", "cuda" or "cuda:N"."""
    if value is None or value == "auto":
        return None
    if isinstance(value, str) and (
        value in ("cpu", "cuda") or (value.startswith("cuda:") and value[5:].isdigit())
    ):
        return value
    raise SpecError(f"--device must be auto, cpu, cuda or cuda:N; got {value!r}")


def _robot(value: Any) -> str | None:
    if value is None:
        return None
    from dexdash.robot.address import parse_address

    try:
        host, port = parse_address(value)
    except ValueError as exc:
        raise SpecError(f"--robot: {exc} (the address `dexdash robot-agent` listens on)") from None
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def _env_name(value: Any) -> str | None:
    if value is None:
        return None
    from dexdash.sim.tasks import task_names

    if value not in task_names():
        raise SpecError(f"--env: unknown env {value!r}; valid: {', '.join(task_names())}")
    return value


def _policy_obs_map(value: Any) -> dict[str, Any] | None:
    from dexdash.policy.agents.obs_map import ObsMap

    return ObsMap.parse(value).to_json()


@dataclass(frozen=True)
class EvalSpec:
    """One evaluation run: the `run_trained_agent.py` flags plus dexdash's own.

    robomimic's flags: `agent` (required), `n_rollouts` (27), `horizon` (None: the
    checkpoint's `experiment.rollout.horizon`, else the task's), `env` (None: the
    checkpoint's env), `render`, `video_path`, `video_skip` (5), `camera_names`
    (agentview), `dataset_path`, `dataset_obs`, `seed` (None: a fresh seed is drawn and
    reported). DexCap's: `json_path`, `error_path`, `hz`, `dp_eval_steps`. dexdash's:
    `workers` (1), `batch_size` (None: 16 for a network, 1 for the expert, a replay and a
    real robot; episodes each worker runs in lockstep), `device` (None: a GPU when there is
    one), `fps` (20), `per_episode_video`, `env_kwargs` (a dict, or its JSON
    text), `trust_checkpoint`, `camera_height` / `camera_width` (512), `robot` (None: the
    simulator; "HOST:PORT": the real robot served by `dexdash robot-agent` there),
    `viser_port` (8080: where `render`'s live viewer starts looking for a free port).
    A policy server agent (`ws://`): `policy_obs_map` (what it is sent, a dict or its JSON
    text: `dexdash.policy.agents.obs_map`), `policy_action_horizon` (steps of each reply's chunk to
    execute; None: the server's, else the chunk's length). `early_stop` (None; an
    `EarlyStop`, a mapping or its JSON text, `{"target": 0.8}`): stop once the success rate
    is decided above or below the target (`dexdash.rollout.early_stop`), at most
    `n_rollouts` episodes.

    Each field is checked and converted when the spec is built (paths become `Path`s, JSON
    text becomes a dict); the spec is frozen, and `replace(**changes)` makes a checked copy.

    Raises:
        SpecError: A field is invalid or conflicts with another; the message names the
            option by its command-line flag, says what was wrong and what is allowed.

    Example:
        ```python
        from dexdash import EvalSpec
        from dexdash.rollout.evaluate import evaluate_spec

        spec = EvalSpec(agent="demo", n_rollouts=10, seed=0, json_path="demo_eval.json")
        result = evaluate_spec(spec)
        EvalSpec(agent="demo", n_rollouts=0)  # SpecError: --n_rollouts must be >= 1; got 0
        ```
    """

    agent: str
    n_rollouts: int = DEFAULT_N_ROLLOUTS
    horizon: int | None = None
    env: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    render: bool = False
    video_path: Path | None = None
    video_skip: int = DEFAULT_VIDEO_SKIP
    camera_names: tuple[str, ...] = DEFAULT_CAMERA_NAMES
    camera_height: int = DEFAULT_CAMERA_SIZE
    camera_width: int = DEFAULT_CAMERA_SIZE
    dataset_path: Path | None = None
    dataset_obs: bool = False
    seed: int | None = None
    json_path: Path | None = None
    error_path: Path | None = None
    hz: float | None = None
    dp_eval_steps: int | None = None
    workers: int = 1
    batch_size: int | None = None
    device: str | None = None
    fps: float = DEFAULT_FPS
    per_episode_video: Path | None = None
    trust_checkpoint: bool = False
    robot: str | None = None
    viser_port: int = DEFAULT_VISER_PORT
    policy_obs_map: dict[str, Any] | None = None
    policy_action_horizon: int | None = None
    early_stop: EarlyStop | None = None

    def __post_init__(self) -> None:
        agent = self.agent
        if isinstance(agent, os.PathLike):
            agent = os.fspath(agent)
        if not isinstance(agent, str) or not agent:
            raise SpecError(
                f"--agent must be a checkpoint path, URL, hf://..., replay:<file> or "
                f"'expert'; got {self.agent!r}"
            )
        values: dict[str, Any] = {
            "agent": agent,
            "n_rollouts": _int("n_rollouts", self.n_rollouts, minimum=1, maximum=MAX_COUNT),
            "horizon": _int("horizon", self.horizon, minimum=1, maximum=MAX_COUNT, optional=True),
            "env": _env_name(self.env),
            "env_kwargs": _env_kwargs(self.env_kwargs),
            "render": _bool("render", self.render),
            "video_path": _path("video_path", self.video_path),
            "video_skip": _int("video_skip", self.video_skip, minimum=1, maximum=MAX_COUNT),
            "camera_names": _cameras(self.camera_names),
            "camera_height": _int(
                "camera_height", self.camera_height, minimum=2, maximum=MAX_CAMERA_SIZE
            ),
            "camera_width": _int(
                "camera_width", self.camera_width, minimum=2, maximum=MAX_CAMERA_SIZE
            ),
            "dataset_path": _path("dataset_path", self.dataset_path),
            "dataset_obs": _bool("dataset_obs", self.dataset_obs),
            "seed": _int("seed", self.seed, minimum=0, maximum=MAX_SEED, optional=True),
            "json_path": _path("json_path", self.json_path),
            "error_path": _path("error_path", self.error_path),
            "hz": _positive_float("hz", self.hz, optional=True),
            "dp_eval_steps": _int(
                "dp_eval_steps", self.dp_eval_steps, minimum=1, maximum=MAX_COUNT, optional=True
            ),
            "workers": _int("workers", self.workers, minimum=1, maximum=MAX_WORKERS),
            "batch_size": _int(
                "batch_size", self.batch_size, minimum=1, maximum=MAX_BATCH_SIZE, optional=True
            ),
            "device": parse_device(self.device),
            "fps": _positive_float("fps", self.fps, maximum=MAX_FPS),
            "per_episode_video": _path("per_episode_video", self.per_episode_video),
            "trust_checkpoint": _bool("trust_checkpoint", self.trust_checkpoint),
            "robot": _robot(self.robot),
            "viser_port": _int("viser_port", self.viser_port, minimum=0, maximum=65535),
            "policy_obs_map": _policy_obs_map(self.policy_obs_map),
            "policy_action_horizon": _int(
                "policy_action_horizon",
                self.policy_action_horizon,
                minimum=1,
                maximum=MAX_COUNT,
                optional=True,
            ),
            "early_stop": None if self.early_stop is None else EarlyStop.parse(self.early_stop),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

        served = [
            _flag(n)
            for n in ("policy_obs_map", "policy_action_horizon")
            if getattr(self, n) is not None
        ]
        if served and not agent.startswith(("ws://", "wss://")):
            raise SpecError(
                f"{' and '.join(served)} only apply to a policy server agent (ws://HOST:PORT, "
                f"wss://...); --agent is {agent!r}"
            )
        if self.render and self.video_path is not None:
            raise SpecError(
                "--render and --video_path are mutually exclusive (as in run_trained_agent.py): "
                "--render shows the rollouts live, --video_path writes them to a file; "
                "pick one"
            )
        if self.real_requested and (self.batch_size or 1) > 1:
            raise SpecError(
                f"--batch_size {self.batch_size}: a real robot runs one episode at a time; "
                "drop --batch_size (or give 1)"
            )
        if self.robot is not None and not self.env_kwargs.get("real", True):
            raise SpecError(
                f'--robot {self.robot} drives a real robot; drop "real": false from --env_kwargs'
            )
        if self.writes_video:
            odd = [
                f"--{n} {getattr(self, n)}"
                for n in ("camera_height", "camera_width")
                if getattr(self, n) % 2
            ]
            if odd:
                raise SpecError(
                    f"video frames need even sizes (H.264, yuv420p); got {', '.join(odd)}"
                )
        if self.hz is not None:
            unused = [
                _flag(n)
                for n in ("video_path", "per_episode_video", "dataset_path")
                if getattr(self, n)
            ]
            if unused:
                raise SpecError(
                    f"--hz measures the action rate without stepping the env, so nothing would "
                    f"be written to {', '.join(unused)}; drop them (--json_path still gets the "
                    "measured rate)"
                )

    @property
    def writes_video(self) -> bool:
        """Whether a video file (`--video_path` or `--per_episode_video`) is written."""
        return self.video_path is not None or self.per_episode_video is not None

    @property
    def real_requested(self) -> bool:
        """Whether the run is on a real robot (`--robot`) or its stand-in (`"real": true`)."""
        return self.robot is not None or bool(self.env_kwargs.get("real", False))

    def replace(self, **changes: Any) -> EvalSpec:
        """A copy with `changes` applied (validated again)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return EvalSpec(**values)

    def check_agent(self, info: Any) -> None:
        """Raise SpecError for flags the agent (its `CheckpointInfo`) cannot take."""
        if self.dp_eval_steps is None:
            return
        if info.algo_name != DIFFUSION_POLICY:
            raise SpecError(
                f"--dp_eval_steps only applies to {DIFFUSION_POLICY} agents; "
                f"{info.source!r} is {info.algo_name}"
            )
        from dexdash.policy.algos.diffusion_policy.config import diffusion_settings

        try:
            diffusion_settings(info.config, dp_eval_steps=self.dp_eval_steps)
        except ValueError as exc:
            raise SpecError(f"--dp_eval_steps {self.dp_eval_steps}: {exc}") from None

    def check_outputs(self) -> None:
        """Raise SpecError for output paths that cannot be written (before any rollout)."""
        for name in ("video_path", "dataset_path", "json_path", "error_path"):
            path = getattr(self, name)
            if path is None:
                continue
            if path.is_dir():
                raise SpecError(f"{_flag(name)} {path} is a directory; expected a file path")
            if not path.parent.is_dir():
                raise SpecError(
                    f"{_flag(name)} {path}: parent directory {path.parent} does not exist"
                )
        from dexdash.policy.agents.ref import AgentRef

        ref = AgentRef.parse(self.agent)
        if (
            ref.kind == "replay"
            and self.dataset_path is not None
            and Path(ref.target).resolve() == self.dataset_path.resolve()
        ):
            raise SpecError(
                f"--dataset_path {self.dataset_path} is the dataset the agent replays; "
                "the rollout file replaces it, so write the rollouts elsewhere"
            )
        video_dir = self.per_episode_video
        if video_dir is not None and video_dir.exists() and not video_dir.is_dir():
            raise SpecError(
                f"--per_episode_video {video_dir} is a file; expected a directory "
                "(it is created if missing)"
            )
