"""A robustness run logged to TensorBoard, MLflow (a sqlite store) and W&B (offline) as one
run: the control's episodes, and each level's rate, interval, delta against the control and
Holm-adjusted p at the run's epoch; read back with each project's own reader."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dexdash.rollout.robustness import run_robustness
from dexdash.spec import EvalSpec
from tests.trackers import wandb_files

GRID = {"obs_noise_std": (0.01,), "action_delay_steps": (2,)}
LEVELS = ("obs_noise_std/0.01", "action_delay_steps/2")
FIGURES = ("success_rate", "ci95_low", "ci95_high", "delta", "p_value_holm")


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("robustness")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(tmp_path)  # MLflow's artifacts of a sqlite store go under the cwd
        spec = EvalSpec(
            agent="demo",
            n_rollouts=3,
            horizon=20,
            seed=0,
            log_to=[f"tensorboard:{tmp_path / 'tb'}", f"mlflow:{uri}", "wandb:dexdash-test"],
            mlflow_experiment="robust",
        )
        result = run_robustness(spec, GRID, progress=False)
        yield result, uri, tmp_path / "tb"


def _rows(result) -> dict[str, dict]:
    return {f"{r['factor']}/{r['level']:g}": r for r in result.table.to_json()["rows"]}


def test_tensorboard_has_one_run_with_a_row_per_level(logged):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    result, _, tb = logged
    (run_dir,) = tb.iterdir()  # one run, not one per level
    assert run_dir.name == "demo-seed0-robustness"
    events = EventAccumulator(str(run_dir), size_guidance={"tensors": 0})
    events.Reload()
    assert [s.step for s in events.Scalars("episode/success")] == [0, 1, 2]  # the control's
    rows = _rows(result)
    for level in LEVELS:
        for figure in FIGURES:
            (point,) = events.Scalars(f"robustness/{level}/{figure}")
            assert point.step == 0
        assert events.Scalars(f"robustness/{level}/success_rate")[0].value == pytest.approx(
            rows[level]["success_rate"]
        )
        assert events.Scalars(f"robustness/{level}/p_value_holm")[0].value == pytest.approx(
            rows[level]["p_value"]
        )
        assert events.Scalars(f"robustness/{level}/delta")[0].value == pytest.approx(
            rows[level]["delta"]
        )
    text = events.Tensors("robustness/text_summary")[0].tensor_proto.string_val[0].decode()
    assert "| factor | level | successes |" in text and "| obs_noise_std | 0.01 |" in text


def test_mlflow_has_the_rows_as_metrics_and_a_file(logged):
    from mlflow.tracking import MlflowClient

    result, uri, _ = logged
    client = MlflowClient(tracking_uri=uri)
    (run,) = client.search_runs([client.get_experiment_by_name("robust").experiment_id])
    assert run.info.run_name == "demo-seed0-robustness"
    rows = _rows(result)
    for level in LEVELS:
        lo, hi = rows[level]["interval"]
        assert run.data.metrics[f"robustness/{level}/ci95_low"] == pytest.approx(lo)
        assert run.data.metrics[f"robustness/{level}/ci95_high"] == pytest.approx(hi)
        assert run.data.metrics[f"robustness/{level}/p_value_holm"] == pytest.approx(
            rows[level]["p_value"]
        )
    saved = json.loads(
        Path(client.download_artifacts(run.info.run_id, "robustness.json")).read_text()
    )
    assert [(r["factor"], r["level"]) for r in saved] == [
        ("obs_noise_std", 0.01),
        ("action_delay_steps", 2),
    ]


def test_wandb_has_the_rows_at_the_epoch_and_a_table(logged, wandb_dir):
    result, _, _ = logged
    run_file = wandb_files.run_named(wandb_dir, "demo-seed0-robustness")
    history = wandb_files.history(run_file)
    (figures,) = [row for row in history if "robustness/obs_noise_std/0.01/success_rate" in row]
    assert figures["epoch"] == 0
    rows = _rows(result)
    for level in LEVELS:
        assert figures[f"robustness/{level}/delta"] == pytest.approx(rows[level]["delta"])
    table = next(row for row in history if "eval/robustness/_type" in row)
    assert table["eval/robustness/_type"] == "table-file" and table["eval/robustness/nrows"] == 2
