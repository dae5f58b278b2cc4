"""A robustness run as trackers, reports and CSV tables read it: `RobustnessRecord`, the
control's run (its `robustness` rows: one per factor level, `LevelRow.to_json()`'s form)
and each level's run.

A tracker logs the control's run with its rows (`robustness_metrics`: each level's rate,
interval, drop against the control and Holm-adjusted p, at the run's epoch); the report
shows the rows as a table and a plot; the CSV has every run's episodes, each row led by its
factor and level (empty for the control).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from dexdash.trackers.record import EPISODE_COLUMNS, RunRecord, csv_table, run_name

if TYPE_CHECKING:
    from dexdash.rollout.robustness import RobustnessResult

__all__ = [
    "RobustnessRecord",
    "level_text",
    "record_of_robustness",
    "robustness_metrics",
    "shown_rows",
]


@dataclass(frozen=True)
class RobustnessRecord:
    """The control's run, its `robustness` rows filled, and each level's run as
    (factor, level, run), in the table's order."""

    run: RunRecord
    levels: tuple[tuple[str, Any, RunRecord], ...]

    @property
    def name(self) -> str:
        return self.run.name

    def csv_text(self) -> str:
        """Every run's episodes as CSV, each row led by its factor and level (the control's
        empty)."""
        runs = [(None, None, self.run), *self.levels]
        rows = [
            {"factor": factor, "level": level, **e.values()}
            for factor, level, run in runs
            for e in run.episodes
        ]
        return csv_table(rows, ("factor", "level", *EPISODE_COLUMNS))


def level_text(level: Any) -> str:
    """A level as the robustness table prints it: `0.3`, `2`, `red`."""
    return f"{level:g}" if isinstance(level, int | float) else str(level)


def _metric_part(text: str) -> str:
    # What every tracker takes in a metric name (MLflow is the strictest).
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", text)


def robustness_metrics(rows: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Each row's figures by metric name, `robustness/<factor>/<level>/<figure>`: its
    `success_rate`, `ci95_low`, `ci95_high`, `delta` (level minus control on the paired
    episodes) and `p_value_holm`; a figure the row has not (no episodes) is left out."""
    out: dict[str, float] = {}
    for row in rows:
        factor, level = _metric_part(str(row["factor"])), _metric_part(level_text(row["level"]))
        prefix = f"robustness/{factor}/{level}"
        interval = row.get("interval") or (None, None)
        figures = {
            "success_rate": row.get("success_rate"),
            "ci95_low": interval[0],
            "ci95_high": interval[1],
            "delta": row.get("delta"),
            "p_value_holm": row.get("p_value"),
        }
        out.update({f"{prefix}/{k}": float(v) for k, v in figures.items() if v is not None})
    return out


def shown_rows(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, str]]:
    """The rows as a table shows them: factor, level, successes, rate, interval, the drop
    against the control, the Holm-adjusted p, whether the level differs, and its job (a
    server's run)."""

    def percent(value: Any, sign: str = "") -> str:
        return "" if value is None else f"{value:{sign}.0%}"

    out = []
    for row in rows:
        lo, hi = row.get("interval") or (None, None)
        out.append(
            {
                "factor": str(row["factor"]),
                "level": level_text(row["level"]),
                "successes": f"{row.get('successes', 0)}/{row.get('n', 0)}",
                "success rate": percent(row.get("success_rate")),
                "95% interval": "" if lo is None else f"{lo:.0%} to {hi:.0%}",
                "delta vs control": percent(row.get("delta"), "+"),
                "p (Holm)": f"{row['p_value']:.3g}",
                "differs": "yes" if row.get("differs") else "",
                **({"job": str(row["job_id"])} if "job_id" in row else {}),
            }
        )
    return out


def record_of_robustness(result: RobustnessResult, *, name: str | None = None) -> RobustnessRecord:
    """The record of a `run_robustness` run (`name`: its name at a tracker, by default the
    agent's and seed's with `-robustness`)."""
    from dexdash.trackers.record import record_of_result

    control = record_of_result(result.control)
    rows = tuple(result.table.to_json()["rows"])
    name = name or f"{run_name(result.control.spec.agent, seed=result.seed)}-robustness"
    levels = tuple(
        (factor, level, record_of_result(run, name=f"{name}-{factor}-{level_text(level)}"))
        for factor, level, run in result.levels
    )
    return RobustnessRecord(run=replace(control, name=name, robustness=rows), levels=levels)
