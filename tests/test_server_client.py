"""`dexdash eval --server` and `dexdash label` as real subprocesses against the real server:
the same results and files as a local `dexdash eval` of the same spec."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import h5py
import imageio.v2 as imageio
import numpy as np

from tests.helpers.prompts import act, real_job, wait_prompt
from tests.helpers.server import TOKEN, wait_for_job
from tests.helpers.waiting import wait_for

EVAL_FLAGS = [
    "--agent", "expert", "--env", "lift_box", "--n_rollouts", "2", "--horizon", "40",
    "--seed", "4", "--camera_height", "64", "--camera_width", "64", "--video_skip", "10",
]  # fmt: skip


def _dexdash(*args: str, token: str | None = TOKEN) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    env.pop("DEXDASH_TOKEN", None)
    if token is not None:
        env["DEXDASH_TOKEN"] = token
    return subprocess.run(
        [sys.executable, "-m", "dexdash", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


def _outputs(folder) -> list[str]:
    return [
        "--json_path", str(folder / "stats.json"),
        "--dataset_path", str(folder / "rollouts.hdf5"),
        "--video_path", str(folder / "all.mp4"),
        "--per_episode_video", str(folder / "episodes"),
    ]  # fmt: skip


def _frames(path) -> int:
    with imageio.get_reader(str(path), format="FFMPEG") as reader:
        return sum(1 for _ in reader)


def test_eval_on_a_server_gives_the_files_and_results_of_a_local_eval(server, tmp_path):
    remote, local = tmp_path / "remote", tmp_path / "local"
    local.mkdir()
    ran = _dexdash("eval", *EVAL_FLAGS, *_outputs(remote), "--server", server.url)
    assert ran.returncode == 0, ran.stderr
    assert "dexdash: job " in ran.stderr
    printed = json.loads(ran.stdout)
    ran_local = _dexdash("eval", *EVAL_FLAGS, *_outputs(local), "--no_progress")
    assert ran_local.returncode == 0, ran_local.stderr

    remote_stats = json.loads((remote / "stats.json").read_text())
    local_stats = json.loads((local / "stats.json").read_text())
    assert remote_stats["Num_Episode"] == local_stats["Num_Episode"] == 2
    assert printed["Success_Rate"] == remote_stats["Success_Rate"]
    for r, loc in zip(remote_stats["episodes"], local_stats["episodes"], strict=True):
        assert (r["index"], r["seed"], r["steps"]) == (loc["index"], loc["seed"], loc["steps"])
        assert r["return"] == loc["return"] and r["success"] == loc["success"]

    with h5py.File(remote / "rollouts.hdf5", "r") as rf, h5py.File(local / "rollouts.hdf5") as lf:
        assert sorted(rf["data"]) == sorted(lf["data"]) == ["demo_0", "demo_1"]
        assert json.loads(rf["data"].attrs["env_args"]) == json.loads(lf["data"].attrs["env_args"])
        for demo in ("demo_0", "demo_1"):
            np.testing.assert_array_equal(rf["data"][demo]["actions"], lf["data"][demo]["actions"])
            np.testing.assert_array_equal(rf["data"][demo]["states"], lf["data"][demo]["states"])
        assert rf["data"].attrs["total"] == lf["data"].attrs["total"]

    assert _frames(remote / "all.mp4") == _frames(local / "all.mp4") > 0
    names = sorted(p.name for p in (remote / "episodes").iterdir())
    assert names == sorted(p.name for p in (local / "episodes").iterdir())
    assert names == ["episode_0000.mp4", "episode_0001.mp4"]


def test_eval_on_a_server_refuses_local_only_flags_and_reports_refusals(server, tmp_path):
    ran = _dexdash("eval", "--agent", "expert", "--render", "--server", server.url)
    assert ran.returncode == 2 and "--render is for a local run" in ran.stderr
    ran = _dexdash("eval", "--agent", "expert", "--n_rollouts", "0", "--server", server.url)
    assert ran.returncode == 2
    assert "the server refused POST /api/jobs (422)" in ran.stderr and "--n_rollouts" in ran.stderr
    ran = _dexdash("eval", "--agent", "expert", "--server", server.url, token=None)
    assert ran.returncode == 2 and "(401)" in ran.stderr and "Bearer" in ran.stderr
    error = tmp_path / "error.txt"
    ran = _dexdash("eval", "--agent", "expert", "--server", "http://127.0.0.1:1", "--error_path",
                   str(error))  # fmt: skip
    assert ran.returncode == 2 and "cannot reach the server" in ran.stderr


def test_a_local_checkpoint_is_uploaded_and_run(server, tmp_path):
    from dexdash.policy.agents.files import demo_checkpoint_path

    ran = _dexdash(
        "eval", "--agent", str(demo_checkpoint_path()), "--n_rollouts", "1", "--horizon", "5",
        "--seed", "2", "--server", server.url, "--no_progress",
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    assert "uploaded" in ran.stderr and "upload:" in ran.stderr
    assert json.loads(ran.stdout)["Num_Episode"] == 1


def test_label_answers_a_prompt_and_corrects_a_past_label(client, server):
    job_id = real_job(client, n_rollouts=1)
    wait_prompt(client, job_id, "ready", 0)
    assert act(client, job_id, action="ready").status_code == 200
    wait_prompt(client, job_id, "stop", 0)
    assert act(client, job_id, action="stop").status_code == 200
    wait_prompt(client, job_id, "label", 0)

    ran = _dexdash("label", "--server", server.url, job_id, "yes", "--by", "erin")
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.strip() == f"job {job_id} episode 0: labelled yes"
    job = wait_for_job(client, job_id)
    assert job["status"] == "completed" and job["stats"]["Num_Success"] == 1

    ran = _dexdash("label", "--server", server.url, job_id, "yes")
    assert ran.returncode == 2 and "(409)" in ran.stderr
    assert "already answered by erin" in ran.stderr and "the first answer wins" in ran.stderr
    ran = _dexdash("label", "--server", server.url, job_id, "maybe")
    assert ran.returncode == 2 and "yes or no" in ran.stderr
    ran = _dexdash("label", "--server", server.url, job_id, "n", "--episode", "0")
    assert ran.returncode == 0, ran.stderr
    episode = client.get(f"/api/jobs/{job_id}/episodes").json()["data"][0]
    assert episode["verdict"] is False
    assert [c["by"] for c in episode["label_history"]] == [
        "erin",
        f"cli:{os.environ.get('USER', 'unknown')}",
    ]
    wait_for(lambda: client.get(f"/api/jobs/{job_id}").json()["stats"]["Num_Success"] == 0)


def test_several_agents_with_a_server_run_as_one_sweep_there(server, tmp_path):
    import torch

    from dexdash.policy.agents.files import demo_checkpoint_path

    raw = torch.load(demo_checkpoint_path(), weights_only=True)
    paths = []
    for epoch in (20, 10):
        raw["variable_state"] = {"epoch": epoch}
        torch.save(raw, tmp_path / f"ckpt_{epoch}.pth")
        paths.append(str(tmp_path / f"ckpt_{epoch}.pth"))
    out = tmp_path / "sweep.json"
    run = _dexdash(
        "eval", "--server", server.url, "--agent", *paths, "--env", "lift_box",
        "--n_rollouts", "2", "--horizon", "4", "--seed", "3", "--json_path", str(out),
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "uploaded" in run.stderr and "dexdash: sweep " in run.stderr
    lines = run.stdout.splitlines()
    assert lines[0].split()[:2] == ["agent", "epoch"]
    # Uploads are named by id; the epochs (from the checkpoints) order the table.
    assert [line.split()[1] for line in lines[1:3]] == ["10", "20"]
    assert "<- best" in lines[1] and "exact McNemar" in lines[-2]
    # Four steps lift nothing: both at 0/2, the best by the tie-break, and the table says so.
    assert lines[-1].startswith("tied on success rate")
    sweep = json.loads(out.read_text())
    assert sweep["status"] == "completed" and sweep["seed"] == 3
    assert [p["epoch"] for p in sweep["points"]] == [10, 20]
    refused = _dexdash("eval", "--server", server.url, "--agent", *paths, "--video_path", "v.mp4")
    assert refused.returncode != 0 and "--video_path with several agents" in refused.stderr
