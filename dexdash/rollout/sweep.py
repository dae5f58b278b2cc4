"""Checkpoint sweeps: one evaluation spec over several agents, on the same seeds.

`expand_agents` turns what a user gives (paths, a directory of checkpoints, a glob such as
`models/model_epoch_*.pth`) into agents; `run_sweep` evaluates each with the same spec
(the same base seed, so episode i of every agent starts from the same state) and ranks
them. The best is the highest success rate (ties: the higher lower bound of the Wilson
interval, then the earlier epoch); whether it is distinguishable from the runner-up is an
exact McNemar test on their paired episodes (`dexdash.stats.sweep.judge`). Agents are ordered
by training epoch when their checkpoints say it (robomimic 0.5's `variable_state`, or an
`epoch<N>` in the file name), else as given.
"""

from __future__ import annotations

import glob
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.errors import SpecError
from dexdash.rollout.eval_result import EvalResult
from dexdash.spec import EvalSpec
from dexdash.stats.sweep import Standing, Verdict, judge
from dexdash.trackers.destination import TRACKER_OPTIONS

__all__ = [
    "Standing",
    "SweepPoint",
    "SweepResult",
    "Verdict",
    "checkpoint_epoch",
    "epoch_order",
    "expand_agents",
    "judge",
    "run_sweep",
    "sweep_table",
]

_EPOCH_IN_NAME = re.compile(r"epoch[_-]?(\d+)", re.IGNORECASE)
# Flags whose files one agent's run writes: several agents would write over each other.
PER_RUN_FILES = ("video_path", "dataset_path", "error_path", "per_episode_video")
# Each agent's run of a sweep, not logged to the trackers (the sweep is, as a whole).
NOT_LOGGED = {"log_to": (), **dict.fromkeys(TRACKER_OPTIONS)}


def expand_agents(agents: list[str]) -> list[str]:
    """Paths, directories (their `*.pth` files; a LeRobot policy folder is one agent) and
    globs, expanded, in the order given (each directory's and glob's matches sorted);
    SpecError for one that matches nothing."""
    from dexdash.policy.lerobot.files import is_policy_dir

    out: list[str] = []
    for agent in agents:
        if is_policy_dir(agent):
            found = [agent]
        elif os.path.isdir(agent):
            found = sorted(str(p) for p in Path(agent).glob("*.pth"))
            if not found:
                raise SpecError(f"--agent {agent}: the directory holds no .pth checkpoint")
        elif glob.has_magic(agent):
            found = sorted(glob.glob(agent))
            if not found:
                raise SpecError(f"--agent {agent}: no file matches the pattern")
        else:
            found = [agent]
        out += [a for a in found if a not in out]
    return out


def checkpoint_epoch(agent: str) -> int | None:
    """The training epoch of a checkpoint file: its `variable_state["epoch"]` (robomimic
    0.5), else an `epoch<N>` in its name; None when neither says (or it is no file)."""
    path = Path(agent)
    if not path.is_file():
        return None
    try:
        from dexdash.policy.checkpoint.file import read_checkpoint

        state = read_checkpoint(path).raw.get("variable_state")
        if isinstance(state, dict) and isinstance(state.get("epoch"), int):
            return int(state["epoch"])
    except Exception:  # not a checkpoint dexdash reads: the evaluation will say why
        pass
    found = _EPOCH_IN_NAME.search(path.stem)
    return int(found.group(1)) if found else None


def epoch_order(agents: Sequence[str], epochs: Mapping[str, int | None]) -> list[str]:
    """`agents` by training epoch when every one has an epoch, else as given."""
    if all(epochs.get(a) is not None for a in agents):
        return sorted(agents, key=lambda a: (epochs[a], agents.index(a)))
    return list(agents)


@dataclass(frozen=True)
class SweepPoint:
    """One agent of a `run_sweep` and its run."""

    agent: str
    epoch: int | None
    result: EvalResult

    def standing(self) -> Standing:
        verdicts = {e.index: (e.seed, bool(e.success)) for e in self.result.episodes}
        return Standing(self.agent, self.epoch, verdicts)


@dataclass(frozen=True)
class SweepResult:
    """The points in evaluation order, and the best against the runner-up."""

    seed: int
    points: tuple[SweepPoint, ...]
    verdict: Verdict

    @property
    def best(self) -> Standing:
        return self.verdict.best

    @property
    def runner_up(self) -> Standing | None:
        return self.verdict.runner_up

    def to_json(self) -> dict[str, Any]:
        """The seed, a row per agent (with its per-episode rows under "episodes", as a
        single run's stats JSON has them), the best, the runner-up and their paired test."""
        return {
            "seed": self.seed,
            "agents": [
                {**p.standing().row(), "episodes": p.result.stats.get("episodes", [])}
                for p in self.points
            ],
            "best": self.best.row(),
            "runner_up": None if self.runner_up is None else self.runner_up.row(),
            "paired_test": self.verdict.comparison(),
        }

    def table(self) -> str:
        """The sweep as a text table, the best marked, and the verdict on the runner-up."""
        return sweep_table(
            [p.standing().row() for p in self.points],
            best=self.best.row(),
            runner_up=None if self.runner_up is None else self.runner_up.row(),
            comparison=self.verdict.comparison(),
        )


def sweep_table(
    rows: Sequence[Mapping[str, Any]],
    *,
    best: Mapping[str, Any] | None,
    runner_up: Mapping[str, Any] | None,
    comparison: Mapping[str, Any] | None,
) -> str:
    """A sweep as text: a line per agent (`Standing.row()`s, or a server sweep's points),
    the best marked, and the paired test of the best against the runner-up."""
    lines = [f"{'agent':<48} {'epoch':>6} {'success':>9} {'95% interval':>15}"]
    for row in rows:
        agent, epoch = str(row["agent"]), row["epoch"]
        mark = "  <- best" if best is not None and agent == best["agent"] else ""
        ci = row["ci95"]
        interval = "-" if ci is None else f"{ci[0]:.0%}-{ci[1]:.0%}"
        name = agent if len(agent) <= 48 else "..." + agent[-45:]
        lines.append(
            f"{name:<48} {'' if epoch is None else epoch:>6} "
            f"{row['successes']:>4}/{row['n']:<4} {interval:>15}{mark}"
        )
    if runner_up is not None and comparison is not None:
        said = "distinguishable" if comparison["distinguishable"] else "not distinguishable"
        a, b = comparison["discordant"]
        lines.append(
            f"best vs runner-up ({runner_up['agent']}): exact McNemar p = "
            f"{comparison['p_value']:.3g} over {comparison['n_pairs']} paired episodes ({a} vs "
            f"{b} discordant): {said} at {comparison['alpha']}"
        )
        if comparison.get("tied"):
            lines.append(
                "tied on success rate: the best is the one with the higher interval bound, "
                "then the earlier epoch"
            )
    return "\n".join(lines)


def run_sweep(spec: EvalSpec, agents: list[str], *, progress: bool = True) -> SweepResult:
    """Evaluate every agent with `spec` (its `agent` replaced) on the same seeds.

    `spec.seed` must be set (every agent faces the same initial states); the per-run
    files (`video_path`, `dataset_path`, `error_path`, `per_episode_video`) would be
    written over by each agent and are refused; `json_path` is the sweep's (written by
    the caller). SpecError names what is wrong. With `log_to`, the sweep is logged to
    each tracker as one entry per checkpoint, at its epoch.
    """
    from dexdash.rollout.evaluate import evaluate_spec

    if len(agents) < 2:
        raise SpecError(f"a sweep needs two or more agents; got {len(agents)}")
    if spec.seed is None:
        raise SpecError("a sweep needs --seed: every agent runs the same seeds")
    given = [name for name in PER_RUN_FILES if getattr(spec, name) is not None]
    if given:
        raise SpecError(
            f"--{given[0]} with several agents: each agent's run would write over it; "
            "evaluate the agents one at a time for their files"
        )
    epochs = {a: checkpoint_epoch(a) for a in agents}
    points = []
    for agent in epoch_order(agents, epochs):
        # A sweep is logged as one entry per checkpoint (below), not as a run per agent.
        each = spec.replace(agent=agent, json_path=None, **NOT_LOGGED)
        result = evaluate_spec(each, progress=progress)
        points.append(SweepPoint(agent, epochs[agent], result))
    verdict = judge([p.standing() for p in points])
    assert verdict is not None  # every run has at least one episode
    sweep = SweepResult(seed=int(spec.seed), points=tuple(points), verdict=verdict)
    if spec.log_to:
        from dexdash.trackers.publish import log_sweep
        from dexdash.trackers.record import record_of_sweep
        from dexdash.trackers.tracker import TrackerSettings

        log_sweep(record_of_sweep(sweep), spec.log_to, TrackerSettings.of(spec))
    return sweep
