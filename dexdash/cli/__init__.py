"""The `dexdash` command line: parses arguments and calls the library.

`COMMANDS` lists the subcommands: `eval` (run a policy: robomimic's `run_trained_agent.py`
flags; with `--server` as a job of a server) and `label` (`dexdash.cli.eval_cmd`), `collect`
and `train` (`dexdash.cli.data_cmd`), `export` (a LeRobotDataset,
`dexdash.cli.export_cmd`), `robot-agent` (`dexdash.cli.robot_cmd`),
`serve-policy` (a checkpoint over openpi's websocket protocol,
`dexdash.cli.serve_policy_cmd`), `report` (a run's HTML page, `dexdash.cli.report_cmd`) and
`serve` (the evaluation server, `dexdash.api.serve`).
A command's module adds its flags and runs it; a new command is a module and an entry here.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dexdash.errors import DexdashError

__all__ = ["COMMANDS", "Command", "build_parser", "main"]


@dataclass(frozen=True)
class Command:
    """A subcommand: its name, the line `dexdash --help` shows for it, the description its
    own `--help` starts with, and the module with its `add_<name>_arguments(parser)` and
    `run_<name>(args)` (the exit code; `<name>` with `_` for `-`). The module is imported
    when the command's flags are added, so a run imports its own command's module alone."""

    name: str
    help: str
    description: str
    module: str

    def _function(self, template: str) -> Callable[..., Any]:
        module = importlib.import_module(self.module)
        return getattr(module, template.format(self.name.replace("-", "_")))

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        self._function("add_{}_arguments")(parser)

    def run(self, args: argparse.Namespace) -> int:
        return self._function("run_{}")(args)


COMMANDS = (
    Command(
        "eval",
        help="evaluate a policy (the flags of robomimic's run_trained_agent.py)",
        description="Roll out a trained agent and write robomimic's outputs (video, HDF5 "
        "rollouts, JSON stats). Takes run_trained_agent.py's flags, DexCap's additions "
        "and dexdash's own; the averaged stats print as JSON at the end.",
        module="dexdash.cli.eval_cmd",
    ),
    Command(
        "report",
        help="write a run's report: one self-contained HTML page",
        description="Write one HTML file that needs nothing else (inline CSS, SVG plots and "
        "poster frames; no request leaves it) with a run's settings, success rate and "
        "interval, the dashboard's plots and a row per episode: from the stats JSON of "
        "`dexdash eval --json_path`, or a server's job or sweep.",
        module="dexdash.cli.report_cmd",
    ),
    Command(
        "label",
        help="answer a server job's success prompt (yes/no), or correct a past label",
        description="Answer the pending 'success? (y/n)' prompt of a real-robot job on a "
        "dexdash server, or with --episode correct the label of a finished episode (the "
        "server keeps every label with who gave it and when).",
        module="dexdash.cli.eval_cmd",
    ),
    Command(
        "robot-agent",
        help="serve a robot (or the simulator standing in for one) to real-robot evaluations",
        description="Run beside the robot and own its hardware: serves `dexdash eval --robot "
        "HOST:PORT` and real-robot jobs, enforcing workspace, speed and hand limits, the "
        "control rate, action deadlines, the e-stop and the controller's heartbeat.",
        module="dexdash.cli.robot_cmd",
    ),
    Command(
        "serve-policy",
        help="serve an agent over openpi's websocket protocol (for ws:// agents)",
        description="Serve a checkpoint (a .pth path, 'demo', an http(s) URL or hf://...) "
        "over openpi's websocket protocol: `dexdash eval --agent ws://HOST:PORT` and openpi "
        "clients evaluate it. Requests of many clients that arrive together are answered "
        "by one forward.",
        module="dexdash.cli.serve_policy_cmd",
    ),
    Command(
        "collect",
        help="record scripted expert demos into a robomimic HDF5 file",
        description="Record scripted expert demos into a robomimic HDF5 file.",
        module="dexdash.cli.data_cmd",
    ),
    Command(
        "train",
        help="train a policy on a robomimic HDF5 dataset",
        description="Train a policy on a robomimic HDF5 dataset and write checkpoints.",
        module="dexdash.cli.data_cmd",
    ),
    Command(
        "export",
        help="write robomimic HDF5 episodes (or a server's job) as a LeRobotDataset",
        description="Export the demos of robomimic HDF5 files (collect's output, an eval's "
        "--dataset_path, a job's episode files) or of a job on a server as a LeRobotDataset "
        "(format v3.0), which LeRobot's own LeRobotDataset reads and trains on.",
        module="dexdash.cli.export_cmd",
    ),
    Command(
        "serve",
        help="run the evaluation server (JSON API, worker pool)",
        description="Run the evaluation server: a JSON API over a queue of rollout jobs "
        "and a pool of worker processes.",
        module="dexdash.api.serve",
    ),
)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of every subcommand (with `only`, a command's name: the flags of
    that command alone, so that a run imports what its own flags need and no more)."""
    parser = argparse.ArgumentParser(
        prog="dexdash",
        description="Evaluation service for learned bimanual dexterous manipulation policies.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        sub = commands.add_parser(command.name, help=command.help, description=command.description)
        if only is None or command.name == only:
            command.add_arguments(sub)
        # `parser`: a command's own usage errors (`args.parser.error`) name its flags.
        sub.set_defaults(run=command.run, parser=sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `dexdash` command; returns the exit code (2 for a DexdashError)."""
    argv = sys.argv[1:] if argv is None else argv
    named = argv[0] if argv and any(c.name == argv[0] for c in COMMANDS) else None
    args = build_parser(named).parse_args(argv)
    try:
        return args.run(args)
    except DexdashError as exc:
        print(f"dexdash: error: {exc}", file=sys.stderr)
        return 2
