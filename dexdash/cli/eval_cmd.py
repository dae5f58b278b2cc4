"""`dexdash eval` (robomimic's `run_trained_agent.py` flags; with `--server` as a job of a
server) and `dexdash label` (answer a server job's success prompt, or correct a label)."""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.cli.args import int_at_least, printed_warnings
from dexdash.contract import CAMERAS
from dexdash.errors import DexdashError

if TYPE_CHECKING:
    from dexdash.rollout.operator import Operator

__all__ = ["add_eval_parser", "add_label_parser"]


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
    "batch_size",
    "device",
    "fps",
    "per_episode_video",
    "trust_checkpoint",
    "robot",
    "viser_port",
    "policy_obs_map",
    "policy_action_horizon",
    "early_stop",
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


def _run_remote_eval(args: argparse.Namespace) -> int:
    from dexdash.server_client import eval_on_server

    def log(message: str) -> None:
        print(message, file=sys.stderr)

    flags = {name: getattr(args, name) for name in (*_EVAL_SPEC_FLAGS, "operator_answers")}
    result = eval_on_server(flags, server=args.server, progress=not args.no_progress, log=log)
    print(json.dumps(result.stats, indent=4))
    return 0


def _run_remote_sweep(args: argparse.Namespace, agents: list[str]) -> int:
    """Several agents with --server: a sweep job of the server; its table on stdout."""
    from dexdash.rollout.sweep import sweep_table
    from dexdash.server_client import sweep_on_server

    def log(message: str) -> None:
        print(message, file=sys.stderr)

    flags = {name: getattr(args, name) for name in _EVAL_SPEC_FLAGS if name != "json_path"}
    sweep = sweep_on_server(flags, agents, server=args.server, log=log)
    print(
        sweep_table(
            sweep["points"],
            best=sweep["best"],
            runner_up=sweep["runner_up"],
            comparison=sweep["comparison"],
        )
    )
    if args.json_path is not None:
        Path(args.json_path).write_text(json.dumps(sweep, indent=4) + "\n")
    return 0


def _run_eval(args: argparse.Namespace) -> int:
    from dexdash.errors import SpecError
    from dexdash.rollout.evaluate import evaluate_spec
    from dexdash.rollout.sweep import expand_agents
    from dexdash.spec import EvalSpec

    try:
        agents = expand_agents(list(args.agent))
    except SpecError as exc:
        args.parser.error(str(exc))
    if len(agents) > 1 and args.server is not None:
        return _run_remote_sweep(args, agents)
    args.agent = agents[0]
    if args.server is not None:  # the server checks the flags, as for any job
        return _run_remote_eval(args)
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
    if len(agents) > 1:
        return _run_sweep(args, spec, agents)
    with printed_warnings():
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


def _run_sweep(args: argparse.Namespace, spec: Any, agents: list[str]) -> int:
    """Several agents: the sweep's table on stdout, its JSON to `--json_path`."""
    from dexdash.errors import SpecError
    from dexdash.rollout.sweep import run_sweep

    with printed_warnings():
        try:
            sweep = run_sweep(spec, agents, progress=not args.no_progress)
        except SpecError as exc:
            args.parser.error(str(exc))
    print(sweep.table())
    if spec.json_path is not None:
        Path(spec.json_path).write_text(json.dumps(sweep.to_json(), indent=4) + "\n")
    return 0


def add_eval_parser(commands: argparse._SubParsersAction) -> None:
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
        nargs="+",
        metavar="AGENT",
        help="checkpoint (.pth path, http(s) URL or hf://owner/repo/file), 'expert', "
        "'replay:<dataset.hdf5>' or a policy server ws://HOST:PORT (openpi's protocol); "
        "several agents, a directory of checkpoints or a glob ('models/model_epoch_*.pth') "
        "run a sweep: every agent on the same seeds, the best named and tested against "
        "the runner-up",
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
        "--batch_size",
        type=int,
        default=None,
        metavar="B",
        help="episodes each worker steps in lockstep, with one policy call per step for all "
        "of them (default: 16 for a network, 1 for the expert, a replay and a real robot)",
    )
    ev.add_argument(
        "--device",
        default=None,
        help="the policy's torch device: auto (a GPU when there is one; the default), cpu, "
        "cuda or cuda:N",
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
        "--policy_obs_map",
        metavar="JSON",
        help="policy server agents (ws://): what the server is sent, a JSON object of "
        'dexdash obs key -> server key, or -> {"key": K, "resize": [H, W]} for an image, or '
        '{"key": K, "const": V} for a constant such as a prompt (default: every obs key as '
        "it is)",
    )
    ev.add_argument(
        "--policy_action_horizon",
        type=int,
        metavar="TA",
        help="policy server agents (ws://): actions of each returned chunk to execute before "
        "the next request (default: the server metadata's action_horizon, else the chunk's "
        "length)",
    )
    ev.add_argument(
        "--early_stop",
        metavar="RULE",
        help='stop once the answer is known: a target success rate (0.8, or {"target": 0.8, '
        '"level": 0.05}: decided above or below it) or, with --server, {"versus": JOB_ID} '
        "(decided better or worse than that job on the same seeds); the error rate holds "
        "however early it stops (level, default 0.05); --n_rollouts is the most it runs",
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


def add_label_parser(commands: argparse._SubParsersAction) -> None:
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
        "--episode", type=int_at_least(0), help="correct this finished episode's label"
    )
    label.add_argument("--by", help="who answers (default: cli:$USER)")
    label.set_defaults(run=_run_label)
