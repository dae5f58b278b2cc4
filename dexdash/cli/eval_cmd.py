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
from dexdash.errors import DexdashError

if TYPE_CHECKING:
    from dexdash.rollout.operator import Operator

__all__ = ["add_eval_arguments", "add_label_arguments", "run_eval", "run_label"]


def _spec_flags(args: argparse.Namespace) -> dict[str, Any]:
    """The run's options as parsed, by name (`dexdash.spec.EvalSpec`'s fields)."""
    from dexdash.options.cli import option_values
    from dexdash.spec import EvalSpec

    return option_values(args, EvalSpec)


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

    flags = {**_spec_flags(args), "operator_answers": args.operator_answers}
    result = eval_on_server(flags, server=args.server, progress=not args.no_progress, log=log)
    print(json.dumps(result.stats, indent=4))
    return 0


def _run_remote_sweep(args: argparse.Namespace, agents: list[str]) -> int:
    """Several agents with --server: a sweep job of the server; its table on stdout."""
    from dexdash.rollout.sweep import sweep_table
    from dexdash.server_client import sweep_on_server

    def log(message: str) -> None:
        print(message, file=sys.stderr)

    flags = {name: value for name, value in _spec_flags(args).items() if name != "json_path"}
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
        sweep_json = _with_episodes(args.server, sweep)
        Path(args.json_path).write_text(json.dumps(sweep_json, indent=4) + "\n")
    return 0


def _with_episodes(server: str, sweep: dict[str, Any]) -> dict[str, Any]:
    """The server's sweep, and a row per agent with its per-episode rows under "agents", as a
    local sweep's JSON has them (what `dexdash report` reads)."""
    from dexdash.server_client import ServerClient

    agents = []
    with ServerClient(server) as client:
        for point in sweep["points"]:
            stats = client.request("GET", f"/api/jobs/{point['job_id']}/artifacts/stats.json")
            agents.append({**point, "episodes": stats.get("episodes", [])})
    return {**sweep, "agents": agents}


def run_eval(args: argparse.Namespace) -> int:
    from dexdash.errors import SpecError
    from dexdash.rollout.evaluate import evaluate_spec
    from dexdash.rollout.sweep import expand_agents
    from dexdash.spec import EvalSpec

    try:
        agents = expand_agents(list(args.agent))
    except SpecError as exc:
        args.parser.error(str(exc))
    if args.robustness is not None and (len(agents) > 1 or args.server is not None):
        args.parser.error(
            "--robustness runs one agent here; for a server's, POST /api/robustness "
            "(or the dashboard's new-job form)"
        )
    if len(agents) > 1 and args.server is not None:
        return _run_remote_sweep(args, agents)
    args.agent = agents[0]
    if args.server is not None:  # the server checks the flags, as for any job
        return _run_remote_eval(args)
    try:
        spec = EvalSpec(**_spec_flags(args))
    except SpecError as exc:
        args.parser.error(str(exc))
    if spec.workers > 1:
        # Mesa's CPU renderer (llvmpipe) renders with a thread per core unless told; with
        # workers the cores are taken, so this process renders on one thread, as its
        # workers do (jobs/eval_pool.py). Set here, not in evaluate(): it lasts the process.
        os.environ.setdefault("LP_NUM_THREADS", "1")
    if spec.seed is None:
        # robomimic leaves such a run unseeded; here it gets a fresh seed, said out loud.
        spec = spec.replace(seed=secrets.randbits(31))
        print(f"dexdash: seed {spec.seed} (pass --seed {spec.seed} to repeat)", file=sys.stderr)
    if len(agents) > 1:
        return _run_sweep(args, spec, agents)
    if args.robustness is not None:
        return _run_robustness(args, spec)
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


def _run_robustness(args: argparse.Namespace, spec: Any) -> int:
    """`--robustness`: the control and each level on the same seeds; the table on stdout,
    its JSON to `--json_path`."""
    from dexdash.errors import SpecError
    from dexdash.perturbation import parse_levels
    from dexdash.rollout.robustness import run_robustness

    with printed_warnings():
        try:
            grid = parse_levels("--robustness", args.robustness)
            result = run_robustness(spec, grid, progress=not args.no_progress)
        except SpecError as exc:
            args.parser.error(str(exc))
    print(result.table.text())
    if spec.json_path is not None:
        Path(spec.json_path).write_text(json.dumps(result.to_json(), indent=4) + "\n")
    return 0


def add_eval_arguments(ev: argparse.ArgumentParser) -> None:
    from dexdash.options.cli import add_option_flags
    from dexdash.spec import EvalSpec

    add_option_flags(ev, EvalSpec)
    # The command's own flags: how the run is answered, where it runs, what it shows.
    ev.add_argument(
        "--operator_answers",
        metavar="FILE",
        help="real robot: read the operator's answers from FILE ('-': stdin, e.g. a pipe), "
        "one per line (empty or y: ready; y/n: success; 'stop after N': stop the episode "
        "after N steps) instead of prompting on a terminal (simulated runs ask nothing)",
    )
    ev.add_argument(
        "--server",
        metavar="URL",
        help="run the rollouts as a job of a `dexdash serve` server (a local checkpoint file "
        "is uploaded) and write the outputs here from its results; the token comes from "
        "$DEXDASH_TOKEN",
    )
    ev.add_argument(
        "--robustness",
        nargs="+",
        metavar="NAME=V1,V2",
        help="a robustness run: the agent unperturbed (the control) and under each level of "
        "each factor, all on the same seeds, tabled with each level's exact McNemar test "
        "against the control (Holm-corrected); 'default' runs a small grid over every "
        "factor (dexdash.perturbation.DEFAULT_GRID)",
    )
    ev.add_argument("--no_progress", action="store_true", help="hide the progress bar")


def run_label(args: argparse.Namespace) -> int:
    from dexdash.server_client import label_on_server

    reply = label_on_server(args.server, args.job, args.answer, episode=args.episode, by=args.by)
    episode = reply.get("episode") or {}
    index = episode.get("index", (reply.get("prompt") or {}).get("episode_index"))
    print(f"job {args.job} episode {index}: labelled {args.answer.lower()}")
    return 0


def add_label_arguments(label: argparse.ArgumentParser) -> None:
    label.add_argument("--server", required=True, metavar="URL", help="the server's URL")
    label.add_argument("job", help="the job id")
    label.add_argument("answer", help="yes or no (y/n)")
    label.add_argument(
        "--episode", type=int_at_least(0), help="correct this finished episode's label"
    )
    label.add_argument("--by", help="who answers (default: cli:$USER)")
