"""The `dexdash` command line: parses arguments and calls the library.

Subcommands: `collect` (scripted demos to HDF5), `train` (a policy from a
dataset) and `serve` (the evaluation server, not available yet).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from dexdash.errors import DexdashError
from dexdash.sim.constants import CAMERAS

TRAIN_ALGOS = ("diffusion_policy", "bc")

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000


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
    from dexdash.policy.train import train

    optional = {k: getattr(args, k) for k in ("device", "batch_size", "checkpoint_every")}
    result = train(
        dataset=args.dataset,
        algo=args.algo,
        out=args.out,
        epochs=args.epochs,
        seed=args.seed,
        **{k: v for k, v in optional.items() if v is not None},
    )
    print(f"final loss: {result.final_loss:.6g}")
    return 0


def _run_serve(args: argparse.Namespace) -> int:
    raise DexdashError("serve is not implemented yet; see README.md for what is available now")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="dexdash",
        description="Evaluation service for learned bimanual dexterous manipulation policies.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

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
    train.set_defaults(run=_run_train)

    serve = commands.add_parser(
        "serve",
        help="run the evaluation server (not available yet)",
        description="Run the evaluation server and dashboard (not available yet).",
    )
    serve.add_argument("--host", default=DEFAULT_HOST, help=f"(default: {DEFAULT_HOST})")
    serve.add_argument(
        "--port", type=_count, default=DEFAULT_PORT, help=f"(default: {DEFAULT_PORT})"
    )
    serve.set_defaults(run=_run_serve)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `dexdash` command; returns the exit code (2 for a DexdashError)."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except DexdashError as exc:
        print(f"dexdash: error: {exc}", file=sys.stderr)
        return 2
