"""`EvalSpec`: the run's options, declared once.

The flags of robomimic's `run_trained_agent.py`, DexCap's and dexdash's own, each a field
declared with `dexdash.options.option`: its `--flag` help, its check, whether a server job
takes it. From these declarations come the flags of `dexdash eval`
(`dexdash.options.cli`), the keywords of `dexdash.evaluate`, the server's job request
(`dexdash.api.schemas.JobCreate`) and the web form's bounds. Every field is checked when the
spec is built; a bad value raises `SpecError` naming the option (by its command-line flag),
what was wrong and what is allowed. Checks between fields are `EvalSpec._check_together`;
checks that need the loaded agent (`--dp_eval_steps` only for an algorithm with inference
steps) are `spec.check_agent(info)`; checks of the output paths are `spec.check_outputs()`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.contract import CAMERAS
from dexdash.errors import SpecError
from dexdash.options import values
from dexdash.options.option import Count, FilePath, Key, Rate, Server, Switch, option, options_of
from dexdash.options.rules import check_outputs, check_together
from dexdash.options.values import json_object, parse_device
from dexdash.perturbation import check_perturb
from dexdash.sim.options import MAX_CAMERA_SIZE, MAX_SEED
from dexdash.trackers.destination import destinations_option, tracker_option

if TYPE_CHECKING:
    from dexdash.rollout.timing import TimingModel
    from dexdash.stats.early_stop import EarlyStop

__all__ = [
    "DEFAULT_CAMERA_SIZE",
    "DEFAULT_N_ROLLOUTS",
    "EvalSpec",
    "json_object",
    "parse_device",
]

DEFAULT_N_ROLLOUTS = 27
DEFAULT_VIDEO_SKIP = 5
DEFAULT_FPS = 20.0
DEFAULT_CAMERA_SIZE = 512
DEFAULT_CAMERA_NAMES = ("agentview",)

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
MAX_AGENT_LENGTH = 4096  # a path or URL, in a job's request
MAX_NAME_LENGTH = 100  # a task or camera name, in a job's request

_VIDEOS = "the server writes one video per episode under runs/<job_id>/videos/"


@dataclass(frozen=True, kw_only=True)
class EvalSpec:
    """One evaluation run: the `run_trained_agent.py` flags plus DexCap's and dexdash's.

    Each field is an option of `dexdash eval` (`--<field>`, its help in `dexdash eval
    --help`) and a keyword of `dexdash.evaluate`; a server job takes those its declaration
    says (the others say why not). Each field is checked and converted when the spec is
    built (paths become `Path`s, JSON text becomes a dict); the spec is frozen, and
    `replace(**changes)` makes a checked copy.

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

    agent: str = option(
        help="checkpoint (.pth path, http(s) URL or hf://owner/repo/file), a bundled demo "
        "('demo', 'demo_vision', 'demo_packaging'), 'expert', 'replay:<dataset.hdf5>' or a "
        "policy server ws://HOST:PORT (openpi's protocol); "
        "several agents, a directory of checkpoints or a glob ('models/model_epoch_*.pth') "
        "run a sweep: every agent on the same seeds, the best named and tested against "
        "the runner-up",
        check=values.agent,
        server=Server(
            json_type=str,
            help="a .pth checkpoint path on the server, a bundled demo ('demo', "
            "'demo_vision', 'demo_packaging'), 'expert', "
            "'replay:<dataset.hdf5>', an http(s) URL, hf://<owner>/<repo>/<file> or a policy "
            "server ws://HOST:PORT (one the server allows: --allow_policy_servers)",
            limits={"max_length": MAX_AGENT_LENGTH},
        ),
        metavar="AGENT",
        nargs="+",
    )
    n_rollouts: int = option(
        DEFAULT_N_ROLLOUTS,
        help=f"number of rollouts (default: {DEFAULT_N_ROLLOUTS})",
        check=Count(1, MAX_COUNT),
    )
    horizon: int | None = option(
        None,
        help="maximum steps per rollout (default: the checkpoint's experiment.rollout.horizon, "
        "else the task's)",
        check=Count(1, MAX_COUNT, optional=True),
    )
    env: str | None = option(
        None,
        help="env name overriding the checkpoint's: a task, as `dexdash.sim.task_names()` "
        "and a server's GET /api/tasks list them",
        check=values.env_name,
        server=Server(json_type=str | None, limits={"max_length": MAX_NAME_LENGTH}),
    )
    env_kwargs: dict[str, Any] = option(
        default_factory=dict,
        help="JSON object updating the checkpoint env's kwargs, e.g. '{\"real\": true}' for "
        "the real-robot stand-in",
        check=values.env_kwargs,
        server=Server(json_type=dict[str, Any]),
        metavar="JSON",
    )
    render: bool = option(
        False,
        help="show the rollouts live in the browser: prints the URL of a 3D viewer (viser) "
        "that follows the running episode and, with --dataset_path, replays finished ones",
        check=Switch(),
        server="every job's running episode is shown by the server's live viewer "
        "(GET /api/viewer; POST /api/viewer/show to pick one)",
    )
    viser_port: int = option(
        DEFAULT_VISER_PORT,
        help=f"with --render: the viewer's port (default: {DEFAULT_VISER_PORT}, or the next "
        "free one; 0: any)",
        check=Count(0, 65535),
        server="the server's live viewer listens on the port `dexdash serve` gives it",
    )
    video_path: Path | None = option(
        None,
        help="write an MP4 of all rollouts, in rollout order",
        check=FilePath(),
        server=f"{_VIDEOS} (pass video: true; fetch them from /api/jobs/{{id}}/artifacts)",
    )
    video_skip: int = option(
        DEFAULT_VIDEO_SKIP,
        help=f"render every N steps (default: {DEFAULT_VIDEO_SKIP})",
        check=Count(1, MAX_COUNT),
    )
    camera_names: tuple[str, ...] = option(
        DEFAULT_CAMERA_NAMES,
        help=f"cameras of the video, side by side ({', '.join(CAMERAS)}; default: "
        f"{' '.join(DEFAULT_CAMERA_NAMES)})",
        check=values.cameras,
        server=Server(
            json_type=list[str], limits={"max_length": 16, "item_max_length": MAX_NAME_LENGTH}
        ),
        metavar="CAM",
        nargs="+",
    )
    camera_height: int = option(
        DEFAULT_CAMERA_SIZE,
        help=f"video height of each camera in pixels (default: {DEFAULT_CAMERA_SIZE})",
        check=Count(2, MAX_CAMERA_SIZE),
    )
    camera_width: int = option(
        DEFAULT_CAMERA_SIZE,
        help=f"video width of each camera in pixels (default: {DEFAULT_CAMERA_SIZE})",
        check=Count(2, MAX_CAMERA_SIZE),
    )
    dataset_path: Path | None = option(
        None,
        help="write the rollouts as a robomimic HDF5 file",
        check=FilePath(),
        server="the server writes each episode's HDF5 under runs/<job_id>/episodes/ "
        "(fetch them from /api/jobs/{id}/artifacts)",
    )
    dataset_obs: bool = option(
        False,
        help="also write obs/next_obs to --dataset_path",
        check=Switch(),
        server=Server(help="also write obs/next_obs to the episode HDF5"),
    )
    seed: int | None = option(
        None,
        help="base seed; rollout i uses a seed derived from it and i (default: a fresh seed, "
        "printed so the run can be repeated)",
        check=Count(0, MAX_SEED, optional=True),
        server=Server(help="base seed (episode i: derived from it and i); default: drawn"),
        evaluate_default=0,  # a notebook's call is reproducible
    )
    json_path: Path | None = option(
        None,
        help="write the averaged stats (and per-rollout table) as JSON",
        check=FilePath(),
        server="the server writes the job's stats to runs/<job_id>/stats.json and returns "
        "them from GET /api/jobs/{id}",
    )
    error_path: Path | None = option(
        None,
        help="if the run fails, write the traceback there",
        check=FilePath(),
        server="a failed episode's traceback is in GET /api/jobs/{id}/episodes and in its "
        "errors/ artifact",
    )
    hz: float | None = option(
        None,
        help="do not roll out: measure the action-computation rate, warn when below HZ",
        check=Rate(optional=True),
        server="measuring the action rate (--hz) is done by `dexdash eval`, not the server",
    )
    dp_eval_steps: int | None = option(
        None,
        help="diffusion policy only: number of denoising steps at inference (DDPM or DDIM)",
        check=Count(1, MAX_COUNT, optional=True),
    )
    workers: int = option(
        1,
        help="rollouts run N at a time, in this process and N-1 spawned ones (default: 1; "
        "real robot: always 1)",
        check=Count(1, MAX_WORKERS),
        server=Server(
            json_type=int | None,
            default=None,
            help="most episodes of this job at once (default: as many as free)",
        ),
    )
    batch_size: int | None = option(
        None,
        help="episodes each worker steps in lockstep, with one policy call per step for all "
        "of them (default: 16 for a network, 1 for the expert, a replay and a real robot)",
        check=Count(1, MAX_BATCH_SIZE, optional=True),
        metavar="B",
    )
    device: str | None = option(
        None,
        help="the policy's torch device: auto (a GPU when there is one; the default), cpu, "
        "cuda or cuda:N",
        check=values.device,
        server="the server's workers run on the server's --device",
    )
    fps: float = option(
        DEFAULT_FPS,
        help=f"frame rate of the videos (default: {DEFAULT_FPS:g})",
        check=Rate(MAX_FPS),
    )
    per_episode_video: Path | None = option(
        None,
        help="also write one MP4 per rollout, DIR/episode_0000.mp4, ...",
        check=FilePath(),
        server=f"{_VIDEOS} (pass video: true)",
        metavar="DIR",
    )
    trust_checkpoint: bool = option(
        False,
        help="allow a checkpoint that needs unsafe unpickling (it can run code: only for "
        "files you trust)",
        check=Switch(),
        server="never taken over HTTP: the server loads checkpoints only with the safe loader",
        flags=("--trust-checkpoint",),
    )
    robot: str | None = option(
        None,
        help="run on the real robot served by `dexdash robot-agent` at HOST:PORT (the "
        "operator answers on the terminal or from --operator_answers)",
        check=values.robot,
        server=Server(
            json_type=str | None,
            help="HOST:PORT of a `dexdash robot-agent`: the job runs on that robot "
            "(a real-robot job: the operator confirms, stops and labels each episode)",
            limits={"max_length": 300},
        ),
        metavar="HOST:PORT",
    )
    policy_obs_map: dict[str, Any] | None = option(
        None,
        help="policy server agents (ws://): what the server is sent, a JSON object of "
        'dexdash obs key -> server key, or -> {"key": K, "resize": [H, W]} for an image, or '
        '{"key": K, "const": V} for a constant such as a prompt (default: every obs key as '
        "it is)",
        check=values.policy_obs_map,
        server=Server(json_type=dict[str, Any] | None),
        metavar="JSON",
    )
    policy_action_horizon: int | None = option(
        None,
        help="policy server agents (ws://): actions of each returned chunk to execute before "
        "the next request (default: the server metadata's action_horizon, else the chunk's "
        "length)",
        check=Count(1, MAX_COUNT, optional=True),
        metavar="TA",
    )
    early_stop: EarlyStop | None = option(
        None,
        help='stop once the answer is known: a target success rate (0.8, or {"target": 0.8, '
        '"level": 0.05}: decided above or below it) or, with --server, {"versus": JOB_ID} '
        "(decided better or worse than that job on the same seeds); the error rate holds "
        "however early it stops (level, default 0.05); --n_rollouts is the most it runs",
        check=values.early_stop,
        server=Server(
            json_type=dict[str, Any] | None,
            help='stop once decided: {"target": RATE} (the success rate above or below '
            'RATE) or {"versus": JOB_ID} (better or worse than a job on the same task and '
            'seeds; seed defaults to that job\'s), with "level" the error rate (0.05); at '
            "most n_rollouts episodes",
        ),
        metavar="RULE",
    )
    # The experiment trackers (`dexdash.trackers`), never a server job's: a job must not make
    # the server connect somewhere.
    log_to: tuple[str, ...] = destinations_option()
    mlflow_experiment: str | None = tracker_option("with mlflow: the experiment's name")
    mlflow_run_id: str | None = tracker_option("with mlflow: log into this (training) run")
    wandb_run_path: str | None = tracker_option("with wandb: resume ENTITY/PROJECT/RUN_ID")
    timing: TimingModel | None = option(
        None,
        help="what the policy's thinking costs in simulated time, a JSON object: "
        '{"latency_ms": MS, "jitter_ms": J} (each request MS plus U(0, J) ms, seeded per '
        'episode) or {"realtime": true} (its measured wall time: not reproducible); the robot '
        "runs the rest of its chunk meanwhile, then holds (default: the world waits)",
        check=values.timing,
        server=Server(json_type=dict[str, Any] | None),
        metavar="JSON",
        keys=(
            Key("--latency_ms", "latency_ms", "each request to the policy takes MS (--timing)"),
            Key("--latency_jitter_ms", "jitter_ms", "plus U(0, J) ms, seeded per episode"),
            Key("--realtime", "realtime", "charge each request's wall time", cli_type=None),
        ),
    )
    perturb: dict[str, Any] = option(
        default_factory=dict,
        help="perturb every episode: NAME=VALUE (repeatable), e.g. friction_scale=0.5, drawn "
        "from each episode's seed (an unknown NAME lists the factors and their ranges)",
        check=check_perturb, server=Server(json_type=dict[str, Any]),
        metavar="NAME=VALUE", action="append",
    )  # fmt: skip

    def __post_init__(self) -> None:
        for each, declared in options_of(type(self)):
            value = declared.check(f"--{each.name}", getattr(self, each.name))
            object.__setattr__(self, each.name, value)
        self._check_together()

    def _check_together(self) -> None:
        """The rules between options (each option's own are its check)."""
        check_together(self)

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
        current = {f.name: getattr(self, f.name) for f in fields(self)}
        current.update(changes)
        return EvalSpec(**current)

    def check_agent(self, info: Any) -> None:
        """Raise SpecError for flags the agent (its `CheckpointInfo`) cannot take: only an
        algorithm of `ALGOS` with inference steps takes `--dp_eval_steps`."""
        if self.dp_eval_steps is None:
            return
        from dexdash.policy.algos import ALGOS, eval_steps_takers

        taker = ALGOS.get(info.algo_name)
        if taker is None or taker.check_steps is None:
            raise SpecError(
                f"--dp_eval_steps only applies to {eval_steps_takers()} agents; "
                f"{info.source!r} is {info.algo_name}"
            )
        try:
            taker.check_steps(info.config, self.dp_eval_steps)
        except ValueError as exc:
            raise SpecError(f"--dp_eval_steps {self.dp_eval_steps}: {exc}") from None

    def check_outputs(self) -> None:
        """Raise SpecError for output paths that cannot be written (before any rollout)."""
        check_outputs(self)
