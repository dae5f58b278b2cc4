"""`--log_to`: a run and a sweep logged to TensorBoard, MLflow (a sqlite store) and W&B
(offline), each read back with that project's own reader."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

from dexdash.errors import SpecError
from dexdash.rollout.sweep import run_sweep
from dexdash.spec import EvalSpec
from dexdash.trackers.record import record_of_result
from tests.trackers import wandb_files
from tests.trackers.conftest import small_eval


def test_a_destination_is_kind_colon_target():
    spec = EvalSpec(agent="demo", log_to=["tensorboard:runs", "mlflow:sqlite:///m.db"])
    assert spec.log_to == ("tensorboard:runs", "mlflow:sqlite:///m.db")
    with pytest.raises(SpecError, match=r"'neptune:x'.*tensorboard:DIR, mlflow:TRACKING_URI"):
        EvalSpec(agent="demo", log_to=["neptune:x"])
    with pytest.raises(SpecError, match="--mlflow_run_id applies to --log_to mlflow"):
        EvalSpec(agent="demo", log_to=["tensorboard:runs"], mlflow_run_id="abc")


def test_a_missing_library_is_refused_before_anything_runs(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if it were not installed
    with pytest.raises(SpecError, match=r"wandb library is not installed.*dexdash\[trackers\]"):
        small_eval(tmp_path, log_to=["wandb:dexdash-test"])
    assert not (tmp_path / "videos").exists()  # nothing ran


def test_the_flag_repeats(tmp_path):
    from dexdash.cli import build_parser

    args = build_parser().parse_args(
        ["eval", "--agent", "demo", "--log_to", "tensorboard:a", "--log_to", "wandb:p"]
    )
    assert args.log_to == ["tensorboard:a", "wandb:p"]


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """One run logged to all three trackers: the result, the MLflow store's URI and the
    TensorBoard directory."""
    tmp_path = tmp_path_factory.mktemp("logged")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(tmp_path)  # MLflow's artifacts of a sqlite store go under the cwd
        result = small_eval(
            tmp_path,
            log_to=[f"tensorboard:{tmp_path / 'tb'}", f"mlflow:{uri}", "wandb:dexdash-test"],
            mlflow_experiment="evals",
            early_stop=0.9,
        )
        yield result, uri, tmp_path / "tb"


def test_a_run_arrives_in_tensorboard(logged):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    result, _, tb = logged
    record = record_of_result(result)
    (run_dir,) = tb.iterdir()
    assert run_dir.name == record.name == "demo-seed0"
    events = EventAccumulator(str(run_dir), size_guidance={"images": 0, "tensors": 0})
    events.Reload()
    scalars = events.Tags()["scalars"]
    success = events.Scalars("episode/success")
    assert [s.step for s in success] == [0, 1, 2]
    assert [bool(s.value) for s in success] == [e.success for e in result.episodes]
    assert [s.value for s in events.Scalars("episode/steps")] == [
        e.horizon for e in result.episodes
    ]
    assert {"episode/seconds", "episode/latency_ms", "eval/success_rate_ci95_low"} <= set(scalars)
    (rate,) = events.Scalars("eval/success_rate")
    assert rate.value == pytest.approx(result.stats["Success_Rate"])
    _, hi = result.stats["Success_Rate_CI95"]
    assert events.Scalars("eval/success_rate_ci95_high")[0].value == pytest.approx(hi)
    texts = {
        t: events.Tensors(t)[0].tensor_proto.string_val[0].decode()
        for t in events.Tags()["tensors"]
    }
    assert "| agent | demo |" in texts["settings/text_summary"]
    assert (
        "early_stop/text_summary" in texts and '"target": 0.9' in texts["early_stop/text_summary"]
    )
    assert "| index | seed | success |" in texts["episodes/text_summary"]
    videos = events.Tags()["images"]
    assert videos == ["videos/episode_0000", "videos/episode_0001", "videos/episode_0002"]
    gif = events.Images("videos/episode_0000")[0].encoded_image_string
    assert gif[:6] == b"GIF89a"


def test_a_run_arrives_in_mlflow(logged):
    from mlflow.tracking import MlflowClient

    result, uri, _ = logged
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("evals")
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.run_name == "demo-seed0" and run.info.status == "FINISHED"
    assert run.data.params["agent"] == "demo" and run.data.params["seed"] == "0"
    assert run.data.params["plan.horizon"] == "30"
    history = client.get_metric_history(run.info.run_id, "episode/success")
    assert sorted((m.step, bool(m.value)) for m in history) == [
        (e.index, e.success) for e in result.episodes
    ]
    assert run.data.metrics["eval/success_rate"] == pytest.approx(result.stats["Success_Rate"])
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"settings.json", "episodes.json", "early_stop.json", "videos"} <= artifacts
    videos = {a.path for a in client.list_artifacts(run.info.run_id, "videos")}
    assert videos == {f"videos/episode_{i:04d}.mp4" for i in range(3)}
    table = json.loads(
        Path(client.download_artifacts(run.info.run_id, "episodes.json")).read_text()
    )
    assert table["columns"][:3] == ["index", "seed", "success"]
    assert len(table["data"]) == 3


def _wandb_history(wandb_dir: Path, name: str = "demo-seed0") -> tuple[Path, list[dict]]:
    run_file = wandb_files.run_named(wandb_dir, name)
    return run_file.parent, wandb_files.history(run_file)


def test_a_run_arrives_in_wandb_offline(logged, wandb_dir):
    result, _, _ = logged
    run_dir, history = _wandb_history(wandb_dir)
    episodes = [row for row in history if "episode/index" in row]
    assert [row["episode/index"] for row in episodes] == [0, 1, 2]
    assert [bool(row["episode/success"]) for row in episodes] == [
        e.success for e in result.episodes
    ]
    (summary,) = [row for row in history if "eval/success_rate" in row]
    assert summary["eval/success_rate"] == pytest.approx(result.stats["Success_Rate"])
    media = next(row for row in history if "eval/episodes/_type" in row)
    assert media["eval/episodes/_type"] == "table-file" and media["eval/episodes/nrows"] == 3
    assert media["videos/episode_0000/_type"] == "video-file"
    table = json.loads((run_dir / "files" / media["eval/episodes/path"]).read_text())
    assert table["columns"][:3] == ["index", "seed", "success"] and len(table["data"]) == 3
    assert list((run_dir / "files" / "media" / "videos" / "videos").glob("episode_0000*.mp4"))


def test_a_sweep_logs_one_entry_per_checkpoint_at_its_epoch(tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from dexdash.policy.agents.files import demo_checkpoint_path

    monkeypatch.chdir(tmp_path)
    raw = torch.load(demo_checkpoint_path(), weights_only=False)
    agents = []
    for epoch in (20, 10):  # two "checkpoints of a training run", given out of order
        raw["variable_state"]["epoch"] = epoch
        torch.save(raw, tmp_path / f"model_epoch_{epoch}.pth")
        agents.append(str(tmp_path / f"model_epoch_{epoch}.pth"))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    training = client.create_run(client.create_experiment("training"), run_name="train")
    spec = EvalSpec(
        agent="demo",
        n_rollouts=2,
        horizon=20,
        seed=1,
        log_to=[f"tensorboard:{tmp_path / 'tb'}", f"mlflow:{uri}"],
        mlflow_run_id=training.info.run_id,
    )
    sweep = run_sweep(spec, agents, progress=False)
    assert [p.epoch for p in sweep.points] == [10, 20]
    (run_dir,) = (tmp_path / "tb").iterdir()
    events = EventAccumulator(str(run_dir))
    events.Reload()
    points = events.Scalars("eval/success_rate")
    assert [p.step for p in points] == [10, 20]
    assert "episode/success" not in events.Tags()["scalars"]  # no run per agent
    history = client.get_metric_history(training.info.run_id, "eval/success_rate")
    assert sorted(m.step for m in history) == [10, 20]
    assert client.get_run(training.info.run_id).info.status == "RUNNING"  # still training's


def test_a_server_run_is_not_logged_from_here():
    from dexdash.server_client import RemoteError, eval_on_server

    with pytest.raises(RemoteError, match=r"--log_to is for a local run.*dexdash serve --log_to"):
        eval_on_server({"agent": "demo", "log_to": ["tensorboard:x"]}, server="http://127.0.0.1:9")
