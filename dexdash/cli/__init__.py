"""The `dexdash` command line: parses arguments and calls the library.

Subcommands: `eval` (run a policy: robomimic's `run_trained_agent.py` flags; with
`--server` as a job of a server) and `label` (`dexdash.cli.eval_cmd`), `collect` and `train`
(`dexdash.cli.data_cmd`), `robot-agent` (`dexdash.cli.robot_cmd`), `serve-policy` (a
checkpoint over openpi's websocket protocol, `dexdash.cli.serve_policy_cmd`) and `serve`
(the evaluation server, `dexdash.api.serve`).
"""

from __future__ import annotations

import argparse
import sys

from dexdash.cli.data_cmd import add_data_parsers
from dexdash.cli.eval_cmd import add_eval_parser, add_label_parser
from dexdash.cli.robot_cmd import add_robot_agent_parser
from dexdash.cli.serve_policy_cmd import add_serve_policy_parser
from dexdash.errors import DexdashError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="dexdash",
        description="Evaluation service for learned bimanual dexterous manipulation policies.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_eval_parser(commands)
    add_label_parser(commands)
    add_robot_agent_parser(commands)
    add_serve_policy_parser(commands)

    add_data_parsers(commands)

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
