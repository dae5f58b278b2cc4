"""Robustness runs: one evaluation spec unperturbed (the control) and under each level of
some perturbation factors, every run on the same seeds.

`run_robustness(spec, grid)` evaluates the control and then each (factor, level) of `grid`
as a run of its own (`spec` with `perturb={factor: level}`), each an ordinary evaluation
(its batches, workers and early stopping as `spec` says), and tables them with
`dexdash.stats.robustness.robustness_table`: each level's exact McNemar test against the
control on their paired episodes, Holm-corrected across the levels.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from dexdash.errors import SpecError
from dexdash.rollout.eval_result import EvalResult
from dexdash.rollout.sweep import NOT_LOGGED, PER_RUN_FILES
from dexdash.spec import EvalSpec
from dexdash.stats.robustness import RobustnessTable, robustness_table

__all__ = ["RobustnessResult", "check_robustness_spec", "levels_of", "run_robustness"]


def levels_of(grid: Mapping[str, Sequence[Any]]) -> list[tuple[str, Any]]:
    """The (factor, level) runs of a grid, in its order."""
    return [(name, level) for name, levels in grid.items() for level in levels]


def check_robustness_spec(spec: EvalSpec) -> None:
    """SpecError unless `spec` can be a robustness run's: a seed (every run faces the same
    scenes), no perturbation of its own (the control is unperturbed), no per-run files."""
    if spec.seed is None:
        raise SpecError("--robustness needs --seed: the control and every level run its seeds")
    if spec.perturb:
        raise SpecError(
            "--robustness runs an unperturbed control and each level; drop --perturb "
            f"({', '.join(spec.perturb)})"
        )
    given = [name for name in PER_RUN_FILES if getattr(spec, name) is not None]
    if given:
        raise SpecError(
            f"--{given[0]} with --robustness: each level's run would write over it; "
            "run one level with --perturb for its files"
        )


def _verdicts(result: EvalResult) -> dict[int, tuple[int, bool]]:
    return {e.index: (e.seed, bool(e.success)) for e in result.episodes}


@dataclass(frozen=True)
class RobustnessResult:
    """The control's run, each level's, and their table."""

    seed: int
    control: EvalResult
    levels: tuple[tuple[str, Any, EvalResult], ...]
    table: RobustnessTable

    def to_json(self) -> dict[str, Any]:
        """The seed, the table, and every run's per-episode rows (each led by its factor
        and level, None for the control's)."""
        runs = [(None, None, self.control), *self.levels]
        episodes = [
            {"factor": factor, "level": level, **row}
            for factor, level, run in runs
            for row in run.stats.get("episodes", [])
        ]
        return {"seed": self.seed, **self.table.to_json(), "episodes": episodes}


def run_robustness(
    spec: EvalSpec, grid: Mapping[str, Sequence[Any]], *, progress: bool = True
) -> RobustnessResult:
    """Evaluate the control (`spec` as it is) and each level of `grid` ({factor: levels},
    checked by `dexdash.perturbation.check_grid`) on the same seeds, and table them. With
    `log_to`, the run is logged to each tracker as a whole: the control's run with a row per
    level (`dexdash.trackers.robustness`)."""
    from dexdash.perturbation import check_grid
    from dexdash.rollout.evaluate import evaluate_spec

    check_robustness_spec(spec)
    grid = check_grid("--robustness", grid)
    logged = spec
    spec = spec.replace(json_path=None, **NOT_LOGGED)
    control = evaluate_spec(spec, progress=progress)
    levels = tuple(
        (name, level, evaluate_spec(spec.replace(perturb={name: level}), progress=progress))
        for name, level in levels_of(grid)
    )
    table = robustness_table(
        _verdicts(control), [(name, level, _verdicts(run)) for name, level, run in levels]
    )
    assert spec.seed is not None
    result = RobustnessResult(seed=spec.seed, control=control, levels=levels, table=table)
    if logged.log_to:
        from dexdash.trackers.publish import log_run
        from dexdash.trackers.robustness import record_of_robustness
        from dexdash.trackers.tracker import TrackerSettings

        log_run(record_of_robustness(result).run, logged.log_to, TrackerSettings.of(logged))
    return result
