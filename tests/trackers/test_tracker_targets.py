"""The trackers' other targets: an existing W&B run resumed (`--wandb_run_path`, its offline
files read back) and an MLflow tracking server over HTTP (a real `mlflow server` on a free
loopback port with a sqlite store, queried with mlflow's client)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.helpers.server import free_port
from tests.trackers import wandb_files
from tests.trackers.conftest import small_eval

MLFLOW_START_S = 120.0  # the server's start, on a loaded machine


def test_an_offline_wandb_run_is_resumed_by_its_path(tmp_path, wandb_dir):
    import wandb

    training = wandb.init(project="dexdash-training", id="train0001", name="training")
    for step in range(3):
        training.log({"loss": 1.0 / (step + 1)})
    training.finish()
    result = small_eval(
        tmp_path, log_to=["wandb:ignored"], wandb_run_path="lab/dexdash-training/train0001"
    )
    first, resumed = wandb_files.run_files(wandb_dir)["train0001"]  # the run's two parts
    assert [sorted(row) for row in wandb_files.history(first)] == [
        ["_runtime", "_step", "_timestamp", "loss"]
    ] * 3  # the training's own, untouched
    (run,) = [
        r.run for r in wandb_files.read_records(resumed) if r.WhichOneof("record_type") == "run"
    ]
    assert (run.run_id, run.entity, run.project) == ("train0001", "lab", "dexdash-training")
    assert run.display_name == "" and run.job_type == ""  # the training run's, not replaced
    history = wandb_files.history(resumed)
    episodes = [row for row in history if "episode/index" in row]
    assert [bool(r["episode/success"]) for r in episodes] == [e.success for e in result.episodes]
    (summary,) = [row for row in history if "eval/success_rate" in row]
    assert summary["eval/success_rate"] == pytest.approx(result.stats["Success_Rate"])


@pytest.fixture
def mlflow_server(tmp_path):
    """A `mlflow server` on a free loopback port, its runs in sqlite under tmp_path and its
    artifacts served from there; skipped, with the reason, when it does not start."""
    port = free_port()
    log = (tmp_path / "mlflow-server.log").open("w")
    command = [
        sys.executable, "-m", "mlflow", "server",
        "--backend-store-uri", f"sqlite:///{tmp_path / 'mlflow.db'}",
        "--artifacts-destination", str(tmp_path / "artifacts"),
        "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
    ]  # fmt: skip
    process = subprocess.Popen(
        command, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + MLFLOW_START_S
    try:
        while True:
            if process.poll() is not None:
                pytest.skip(
                    f"mlflow server exited ({process.returncode}): "
                    + (tmp_path / "mlflow-server.log").read_text()[-2000:]
                )
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=2) as reply:
                    if reply.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                pytest.skip(f"mlflow server did not answer on {url} in {MLFLOW_START_S:.0f} s")
            time.sleep(0.5)
        yield url
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGTERM)  # the server and its worker
            try:  # its launcher may outlive its worker: killed after a short wait
                process.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait(30)
        log.close()


def test_a_run_is_logged_to_an_mlflow_server_over_http(tmp_path, mlflow_server):
    from mlflow.tracking import MlflowClient

    result = small_eval(tmp_path, log_to=[f"mlflow:{mlflow_server}"], mlflow_experiment="http")
    client = MlflowClient(tracking_uri=mlflow_server)
    (run,) = client.search_runs([client.get_experiment_by_name("http").experiment_id])
    assert run.info.run_name == "demo-seed0" and run.info.status == "FINISHED"
    assert run.data.metrics["eval/success_rate"] == pytest.approx(result.stats["Success_Rate"])
    history = client.get_metric_history(run.info.run_id, "episode/steps")
    assert sorted((m.step, m.value) for m in history) == [
        (e.index, float(e.horizon)) for e in result.episodes
    ]
    videos = {a.path for a in client.list_artifacts(run.info.run_id, "videos")}
    assert videos == {f"videos/episode_{i:04d}.mp4" for i in range(3)}
    served = tmp_path / "artifacts"  # the server wrote them, not this process
    assert list(served.rglob("episode_0000.mp4")) and list(served.rglob("episodes.json"))
    assert not (Path.cwd() / "mlruns").exists()
