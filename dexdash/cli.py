"""The `dexdash` command line: parses arguments and calls the library.

Subcommands: `eval` (run a policy: robomimic's `run_trained_agent.py` flags; with
`--server` as a job of a server), `collect` (scripted demos to HDF5), `train` (a policy from
a dataset), `serve` (the evaluation server) and `label` (answer a server job's success
prompt, or correct a label).
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from dexdash.errors import DexdashError
from dexdash.sim.constants import CAMERAS

if TYPE_CHECKING:
    from dexdash.rollout.operator import Operator

TRAIN_ALGOS = ("diffusion_policy", "bc")


def _int_at_least(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer; got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}; got {value}")
        return value

    parse.__name__ = f"int>={minimum}"
    return parse


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number; got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0; got {value}")
    return value


def _json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON ({exc.msg}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object; got {type(value).__name__}")
    return value


_count = _int_at_least(1)
_seed = _int_at_least(0)


def _run_collect(args: argparse.Namespace) -> int:
    from dexdash.sim.collect import collect_demos

    result = collect_demos(
        task=args.task,
        n=args.n,
        seed=args.seed,
        out=args.out,
        overwrite=args.overwrite,
        camera_names=list(args.camera_names),
        record_obs=not args.no_obs,
        horizon=args.horizon,
        keep_failed=args.keep_failed,
    )
    print(f"{result.path}: {result.n_success}/{result.n_episodes} episodes successful")
    return 0


def _run_train(args: argparse.Namespace) -> int:
    import torch

    from dexdash.policy.train import train

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    optional = {k: getattr(args, k) for k in ("device", "batch_size", "checkpoint_every", "lr")}
    result = train(
        dataset=args.dataset,
        algo=args.algo,
        out=args.out,
        epochs=args.epochs,
        seed=args.seed,
        config_overrides=args.config,
        **{k: v for k, v in optional.items() if v is not None},
    )
    print(f"final loss: {result.final_loss:.6g}")
    return 0


_EVAL_SPEC_FLAGS = (
    "agent",
    "n_rollouts",
    "horizon",
    "env",
    "env_kwargs",
    "render",
    "video_path",
    "video_skip",
    "camera_names",
    "camera_height",
    "camera_width",
    "dataset_path",
    "dataset_obs",
    "seed",
    "json_path",
    "error_path",
    "hz",
    "dp_eval_steps",
    "workers",
    "fps",
    "per_episode_video",
    "trust_checkpoint",
    "robot",
    "viser_port",
)


def _operator_answers(source: str) -> list[str]:
    """The lines of `--operator_answers FILE` (`-`: stdin), one answer each."""
    if source == "-":
        return sys.stdin.read().splitlines()
    try:
        return Path(source).read_text().splitlines()
    except OSError as exc:
        raise DexdashError(f"--operator_answers {source}: cannot read: {exc.strerror}") from None


def _operator_factory(args: argparse.Namespace) -> Callable[[], Operator]:
    """What answers a real-robot run's prompts: scripted answers, else the terminal.

    Called only once the env is known to be a real robot; `StdinOperator` then refuses at
    once when stdin is not a terminal.
    """
    from dexdash.rollout.operator import ScriptedOperator, StdinOperator

    if args.operator_answers is None:
        return StdinOperator
    source = args.operator_answers

    def scripted() -> Operator:
        from dexdash.errors import SpecError

        try:
            return ScriptedOperator(_operator_answers(source))
        except ValueError as exc:
            raise SpecError(f"--operator_answers {source}: {exc}") from None

    return scripted


def _print_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: object = None,
    line: str | None = None,
) -> None:
    print(f"dexdash: warning: {message}", file=sys.stderr)


def _run_remote_eval(args: argparse.Namespace) -> int:
    from dexdash.server_client import eval_on_server

    def log(message: str) -> None:
        print(message, file=sys.stderr)

    flags = {name: getattr(args, name) for name in (*_EVAL_SPEC_FLAGS, "operator_answers")}
    result = eval_on_server(flags, server=args.server, progress=not args.no_progress, log=log)
    print(json.dumps(result.stats, indent=4))
    return 0


def _run_eval(args: argparse.Namespace) -> int:
    if args.server is not None:  # the server checks the flags, as for any job
        return _run_remote_eval(args)
    from dexdash.errors import SpecError
    from dexdash.rollout.evaluate import evaluate_spec
    from dexdash.spec import EvalSpec

    try:
        spec = EvalSpec(**{name: getattr(args, name) for name in _EVAL_SPEC_FLAGS})
    except SpecError as exc:
        args.parser.error(str(exc))
    if spec.workers > 1:
        # Mesa's CPU renderer (llvmpipe) renders with a thread per core unless told; with
        # workers the cores are taken, so this process renders on one thread, as its
        # workers do (rollout/parallel.py). Set here, not in evaluate(): it lasts the process.
        os.environ.setdefault("LP_NUM_THREADS", "1")
    if spec.seed is None:
        # robomimic leaves such a run unseeded; here it gets a fresh seed, said out loud.
        spec = spec.replace(seed=secrets.randbits(31))
        print(f"dexdash: seed {spec.seed} (pass --seed {spec.seed} to repeat)", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.showwarning = _print_warning
        try:
            result = evaluate_spec(
                spec, make_operator=_operator_factory(args), progress=not args.no_progress
            )
        except SpecError as exc:
            args.parser.error(str(exc))
    if result.rate is not None:
        print(json.dumps(result.stats, indent=4))
        return 0
    averaged = {k: v for k, v in result.stats.items() if k != "episodes"}
    print(json.dumps(averaged, indent=4))
    return 0


def _add_eval_parser(commands: argparse._SubParsersAction) -> None:
    from dexdash.spec import (
        DEFAULT_CAMERA_NAMES,
        DEFAULT_CAMERA_SIZE,
        DEFAULT_FPS,
        DEFAULT_N_ROLLOUTS,
        DEFAULT_VIDEO_SKIP,
    )

    ev = commands.add_parser(
        "eval",
        help="evaluate a policy (the flags of robomimic's run_trained_agent.py)",
        description="Roll out a trained agent and write robomimic's outputs (video, HDF5 "
        "rollouts, JSON stats). Takes run_trained_agent.py's flags, DexCap's additions "
        "and dexdash's own; the averaged stats print as JSON at the end.",
    )
    ev.add_argument(
        "--agent",
        required=True,
        help="checkpoint (.pth path, http(s) URL or hf://owner/repo/file), 'expert' or "
        "'replay:<dataset.hdf5>'",
    )
    ev.add_argument(
        "--n_rollouts",
        type=int,
        default=DEFAULT_N_ROLLOUTS,
        help=f"number of rollouts (default: {DEFAULT_N_ROLLOUTS})",
    )
    ev.add_argument(
        "--horizon",
        type=int,
        help="maximum steps per rollout (default: the checkpoint's experiment.rollout.horizon, "
        "else the task's)",
    )
    ev.add_argument("--env", help="env name overriding the checkpoint's (lift_box, pick_place)")
    ev.add_argument(
        "--env_kwargs",
        metavar="JSON",
        help="JSON object updating the checkpoint env's kwargs, e.g. '{\"real\": true}' for "
        "the real-robot stand-in",
    )
    ev.add_argument(
        "--render",
        action="store_true",
        help="show the rollouts live in the browser: prints the URL of a 3D viewer (viser) "
        "that follows the running episode and, with --dataset_path, replays finished ones",
    )
    ev.add_argument(
        "--viser_port",
        type=int,
        default=8080,
        help="with --render: the viewer's port (default: 8080, or the next free one; 0: any)",
    )
    ev.add_argument("--video_path", help="write an MP4 of all rollouts, in rollout order")
    ev.add_argument(
        "--video_skip",
        type=int,
        default=DEFAULT_VIDEO_SKIP,
        help=f"render every N steps (default: {DEFAULT_VIDEO_SKIP})",
    )
    ev.add_argument(
        "--camera_names",
        nargs="+",
        default=list(DEFAULT_CAMERA_NAMES),
        metavar="CAM",
        help=f"cameras of the video, side by side ({', '.join(CAMERAS)}; default: "
        f"{' '.join(DEFAULT_CAMERA_NAMES)})",
    )
    for side in ("height", "width"):
        ev.add_argument(
            f"--camera_{side}",
            type=int,
            default=DEFAULT_CAMERA_SIZE,
            help=f"video {side} of each camera in pixels (default: {DEFAULT_CAMERA_SIZE})",
        )
    ev.add_argument("--dataset_path", help="write the rollouts as a robomimic HDF5 file")
    ev.add_argument(
        "--dataset_obs", action="store_true", help="also write obs/next_obs to --dataset_path"
    )
    ev.add_argument(
        "--seed",
        type=int,
        help="base seed; rollout i uses a seed derived from it and i (default: a fresh seed, "
        "printed so the run can be repeated)",
    )
    ev.add_argument("--json_path", help="write the averaged stats (and per-rollout table) as JSON")
    ev.add_argument("--error_path", help="if the run fails, write the traceback there")
    ev.add_argument(
        "--hz",
        type=float,
        help="do not roll out: measure the action-computation rate, warn when below HZ",
    )
    ev.add_argument(
        "--dp_eval_steps",
        type=int,
        help="diffusion policy only: number of denoising steps at inference (DDPM or DDIM)",
    )
    ev.add_argument(
        "--workers",
        type=int,
        default=1,
        help="rollouts run N at a time, in this process and N-1 spawned ones (default: 1; "
        "real robot: always 1)",
    )
    ev.add_argument(
        "--fps",
        type=float,
        default=DEFAULT_FPS,
        help=f"frame rate of the videos (default: {DEFAULT_FPS:g})",
    )
    ev.add_argument(
        "--per_episode_video",
        metavar="DIR",
        help="also write one MP4 per rollout, DIR/episode_0000.mp4, ...",
    )
    ev.add_argument(
        "--trust_checkpoint",
        "--trust-checkpoint",
        action="store_true",
        help="allow a checkpoint that needs unsafe unpickling (it can run code: only for "
        "files you trust)",
    )
    ev.add_argument(
        "--operator_answers",
        metavar="FILE",
        help="real robot: read the operator's answers from FILE ('-': stdin, e.g. a pipe), "
        "one per line (empty or y: ready; y/n: success; 'stop after N': stop the episode "
        "after N steps) instead of prompting on a terminal (simulated runs ask nothing)",
    )
    ev.add_argument(
        "--robot",
        metavar="HOST:PORT",
        help="run on the real robot served by `dexdash robot-agent` at HOST:PORT (the "
        "operator answers on the terminal or from --operator_answers)",
    )
    ev.add_argument(
        "--server",
        metavar="URL",
        help="run the rollouts as a job of a `dexdash serve` server (a local checkpoint file "
        "is uploaded) and write the outputs here from its results; the token comes from "
        "$DEXDASH_TOKEN",
    )
    ev.add_argument("--no_progress", action="store_true", help="hide the progress bar")
    ev.set_defaults(run=_run_eval, parser=ev)


def _run_label(args: argparse.Namespace) -> int:
    from dexdash.server_client import label_on_server

    reply = label_on_server(args.server, args.job, args.answer, episode=args.episode, by=args.by)
    episode = reply.get("episode") or {}
    index = episode.get("index", (reply.get("prompt") or {}).get("episode_index"))
    print(f"job {args.job} episode {index}: labelled {args.answer.lower()}")
    return 0


def _add_label_parser(commands: argparse._SubParsersAction) -> None:
    label = commands.add_parser(
        "label",
        help="answer a server job's success prompt (yes/no), or correct a past label",
        description="Answer the pending 'success? (y/n)' prompt of a real-robot job on a "
        "dexdash server, or with --episode correct the label of a finished episode (the "
        "server keeps every label with who gave it and when).",
    )
    label.add_argument("--server", required=True, metavar="URL", help="the server's URL")
    label.add_argument("job", help="the job id")
    label.add_argument("answer", help="yes or no (y/n)")
    label.add_argument(
        "--episode", type=_int_at_least(0), help="correct this finished episode's label"
    )
    label.add_argument("--by", help="who answers (default: cli:$USER)")
    label.set_defaults(run=_run_label)


def _run_robot_agent(args: argparse.Namespace) -> int:
    from dexdash.robot.agent import AgentSettings, run_agent
    from dexdash.robot.drivers import make_driver
    from dexdash.robot.safety import SafetyLimits

    if args.driver == "sim":
        if args.driver_config is not None:
            args.parser.error("--driver_config is for --driver deoxys_leap")
        options = {"task": args.task, "latency_s": args.latency_s, "obs_noise": args.obs_noise}
    else:
        if args.latency_s or args.obs_noise:
            args.parser.error("--latency_s and --obs_noise are for --driver sim")
        options = {"driver_config": args.driver_config}
    try:
        limits = SafetyLimits() if args.limits is None else SafetyLimits.from_file(args.limits)
        settings = AgentSettings(
            task=args.task,
            hz=args.hz,
            deadline_s=args.deadline_s,
            heartbeat_timeout_s=args.heartbeat_timeout_s,
            limits=limits,
        )
        driver = make_driver(args.driver, **options)
    except (OSError, ValueError) as exc:
        args.parser.error(str(exc))
    run_agent(driver, settings, host=args.host, port=args.port)
    return 0


def _add_robot_agent_parser(commands: argparse._SubParsersAction) -> None:
    from dexdash.robot.address import DEFAULT_PORT
    from dexdash.robot.agent import DEFAULT_HEARTBEAT_TIMEOUT_S
    from dexdash.robot.drivers import DRIVERS
    from dexdash.robot.timing import DEFAULT_DEADLINE_PERIODS, DEFAULT_HZ

    agent = commands.add_parser(
        "robot-agent",
        help="serve a robot (or the simulator standing in for one) to real-robot evaluations",
        description="Run beside the robot and own its hardware: serves `dexdash eval --robot "
        "HOST:PORT` and real-robot jobs, enforcing workspace, speed and hand limits, the "
        "control rate, action deadlines, the e-stop and the controller's heartbeat.",
    )
    agent.add_argument("--driver", required=True, choices=DRIVERS, help="the hardware driver")
    agent.add_argument("--host", default="127.0.0.1", help="address to listen on")
    agent.add_argument(
        "--port", type=_int_at_least(0), default=DEFAULT_PORT, help="port (0: any free port)"
    )
    agent.add_argument(
        "--hz", type=_positive_float, default=DEFAULT_HZ, help="control rate (default: 20)"
    )
    agent.add_argument("--task", default="lift_box", help="the task (the sim driver's scene)")
    agent.add_argument(
        "--deadline_s",
        type=_positive_float,
        help="drop an action whose observation is older than this on arrival (default: "
        f"{DEFAULT_DEADLINE_PERIODS:g} control periods)",
    )
    agent.add_argument(
        "--heartbeat_timeout_s",
        type=_positive_float,
        default=DEFAULT_HEARTBEAT_TIMEOUT_S,
        help="hold the robot when the controller is silent this long",
    )
    agent.add_argument(
        "--limits", metavar="JSON", help="safety limits file (workspace per arm, speeds)"
    )
    agent.add_argument(
        "--latency_s", type=float, default=0.0, help="sim driver: delay every observation"
    )
    agent.add_argument(
        "--obs_noise", type=float, default=0.0, help="sim driver: observation noise std"
    )
    agent.add_argument(
        "--driver_config", metavar="JSON", help="deoxys_leap driver: its wiring and gains"
    )
    agent.set_defaults(run=_run_robot_agent, parser=agent)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="dexdash",
        description="Evaluation service for learned bimanual dexterous manipulation policies.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_eval_parser(commands)
    _add_label_parser(commands)
    _add_robot_agent_parser(commands)

    collect = commands.add_parser(
        "collect",
        help="record scripted expert demos into a robomimic HDF5 file",
        description="Record scripted expert demos into a robomimic HDF5 file.",
    )
    collect.add_argument("--task", required=True, help="task name, e.g. lift_box or pick_place")
    collect.add_argument("--n", required=True, type=_count, help="number of episodes")
    collect.add_argument("--seed", required=True, type=_seed, help="seed of the first episode")
    collect.add_argument("--out", required=True, type=Path, help="HDF5 file to write")
    collect.add_argument(
        "--overwrite", action="store_true", help="replace --out if it already exists"
    )
    collect.add_argument(
        "--camera_names",
        nargs="+",
        default=[],
        metavar="CAM",
        help=f"cameras whose images are recorded as obs/<cam>_image ({', '.join(CAMERAS)}; "
        "default: none, low-dim observations only)",
    )
    collect.add_argument(
        "--horizon", type=_count, help="maximum steps per episode (default: the task's)"
    )
    collect.add_argument(
        "--keep_failed", action="store_true", help="also write episodes the expert failed"
    )
    collect.add_argument(
        "--no_obs", action="store_true", help="record only actions and states, no observations"
    )
    collect.set_defaults(run=_run_collect)

    train = commands.add_parser(
        "train",
        help="train a policy on a robomimic HDF5 dataset",
        description="Train a policy on a robomimic HDF5 dataset and write checkpoints.",
    )
    train.add_argument("--dataset", required=True, type=Path, help="robomimic HDF5 dataset")
    train.add_argument("--algo", required=True, choices=TRAIN_ALGOS, help="algorithm")
    train.add_argument("--out", required=True, type=Path, help="where checkpoints are written")
    train.add_argument("--epochs", required=True, type=_count, help="training epochs")
    train.add_argument("--seed", required=True, type=_seed, help="random seed")
    train.add_argument("--device", help="torch device, e.g. cpu or cuda:0 (default: the trainer's)")
    train.add_argument("--batch_size", type=_count, help="batch size (default: the trainer's)")
    train.add_argument(
        "--checkpoint_every", type=_count, metavar="K", help="save a checkpoint every K epochs"
    )
    train.add_argument("--lr", type=_positive_float, help="learning rate (default: the config's)")
    train.add_argument(
        "--threads",
        type=_count,
        help="CPU threads for torch (default: torch's; 1 is much faster on a shared machine)",
    )
    train.add_argument(
        "--config",
        type=_json_object,
        metavar="JSON",
        help="overrides merged into the algorithm's robomimic-style default config, e.g. "
        '\'{"algo": {"unet": {"down_dims": [32, 64, 128]}}}\'',
    )
    train.set_defaults(run=_run_train)

    serve = commands.add_parser(
        "serve",
        help="run the evaluation server (JSON API, worker pool)",
        description="Run the evaluation server: a JSON API over a queue of rollout jobs "
        "and a pool of worker processes.",
    )
    from dexdash.api.serve import add_serve_arguments

    add_serve_arguments(serve)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `dexdash` command; returns the exit code (2 for a DexdashError)."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except DexdashError as exc:
        print(f"dexdash: error: {exc}", file=sys.stderr)
        return 2
