"""`dexdash eval`: run_trained_agent.py's flags, outputs and exit codes, in and out of process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from dexdash.cli import main

REPO_ROOT = Path(__file__).resolve().parents[1]
ROBOMIMIC_FLAGS = (
    "--agent",
    "--n_rollouts",
    "--horizon",
    "--env",
    "--render",
    "--video_path",
    "--video_skip",
    "--camera_names",
    "--dataset_path",
    "--dataset_obs",
    "--seed",
)
DEXCAP_FLAGS = ("--json_path", "--error_path", "--hz", "--dp_eval_steps")
DEXDASH_FLAGS = (
    "--early_stop",
    "--workers",
    "--fps",
    "--per_episode_video",
    "--env_kwargs",
    "--trust_checkpoint",
    "--camera_height",
    "--camera_width",
    "--operator_answers",
)
SIM = ("--agent", "expert", "--env", "lift_box", "--no_progress")


def run_cli(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    python_path = [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(python_path)}
    return subprocess.run(
        [sys.executable, "-m", "dexdash", "eval", *args],
        input=stdin,
        stdin=subprocess.DEVNULL if stdin is None else None,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO_ROOT,
        env=env,
    )


def run_main(capsys, *args: str) -> tuple[int, str, str]:
    """`dexdash eval ARGS` in this process: (exit code, stdout, stderr)."""
    try:
        code = main(["eval", *args])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_help_lists_every_flag(capsys):
    code, out, _ = run_main(capsys, "--help")
    assert code == 0 and out.startswith("usage: dexdash eval")
    for flag in (*ROBOMIMIC_FLAGS, *DEXCAP_FLAGS, *DEXDASH_FLAGS):
        assert flag in out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((), "the following arguments are required: --agent"),
        (("--agent", "expert", "--n_rollouts", "many"), "argument --n_rollouts: invalid int"),
        (("--agent", "expert", "--n_rollouts", "0"), "--n_rollouts must be >= 1; got 0"),
        (("--agent", "expert", "--video_skip", "0"), "--video_skip must be >= 1"),
        (("--agent", "expert", "--workers", "0"), "--workers must be >= 1"),
        (("--agent", "expert", "--fps", "0"), "--fps must be a finite number > 0"),
        (("--agent", "expert", "--camera_names", "nose"), "unknown camera(s) 'nose'"),
        (("--agent", "expert", "--env_kwargs", "{real: 1}"), "--env_kwargs must be a JSON"),
        (("--agent", "expert", "--env", "moon"), "--env: unknown env 'moon'"),
        (
            ("--agent", "expert", "--render", "--video_path", "v.mp4"),
            "--render and --video_path are mutually exclusive",
        ),
        (
            ("--agent", "expert", "--env", "lift_box", "--dp_eval_steps", "3"),
            "--dp_eval_steps only applies to diffusion_policy agents",
        ),
        (("--agent", "expert", "--n_rollouts", "1"), "does not say which env it acts in"),
        (("--agent", "expert", "--early_stop", "high"), '--early_stop takes {"target": RATE}'),
        (
            ("--agent", "expert", "--dataset_path", "/no/such/dir/d.hdf5"),
            "parent directory /no/such/dir does not exist",
        ),
    ],
)
def test_bad_flags_are_argparse_errors(capsys, args, message):
    code, out, err = run_main(capsys, *args)
    assert code == 2 and out == ""
    assert "usage: dexdash eval" in err
    assert "dexdash eval: error: " in err and message in err


def test_eval_prints_the_averaged_stats_and_writes_files(capsys, tmp_path):
    stats_path, dataset = tmp_path / "stats.json", tmp_path / "rollouts.hdf5"
    code, out, err = run_main(
        capsys,
        *SIM,
        "--n_rollouts",
        "2",
        "--horizon",
        "12",
        "--seed",
        "3",
        "--workers",
        "2",
        "--json_path",
        str(stats_path),
        "--dataset_path",
        str(dataset),
    )
    assert code == 0, err
    printed = json.loads(out)
    written = json.loads(stats_path.read_text())
    assert printed == {k: v for k, v in written.items() if k != "episodes"}
    assert printed["Num_Episode"] == 2 and printed["Horizon"] == 12.0
    assert [row["steps"] for row in written["episodes"]] == [12, 12]
    with h5py.File(dataset, "r") as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1"]


# What a simulated evaluation of a checkpoint has no use for: the server's stack, the
# viewer, the video and table writers, diffusers (dexdash has its own sampler), trackers,
# h5py (without --dataset_path) and the modules of the other commands.
NOT_IMPORTED_BY_EVAL = (
    "fastapi",
    "starlette",
    "uvicorn",
    "httpx",
    "requests",
    "websockets",
    "ray",
    "viser",
    "imageio",
    "av",
    "cv2",
    "diffusers",
    "scipy",
    "pyarrow",
    "pandas",
    "matplotlib",
    "huggingface_hub",
    "wandb",
    "mlflow",
    "h5py",
    "dexdash.api",
    "dexdash.jobs",
    "dexdash.viz",
    "dexdash.serving",
    "dexdash.report",
    "dexdash.robot",
    "dexdash.server_client",
    "dexdash.policy.train",
    "dexdash.cli.data_cmd",
    "dexdash.cli.export_cmd",
    "dexdash.cli.report_cmd",
    "dexdash.cli.robot_cmd",
    "dexdash.cli.serve_policy_cmd",
)


def test_an_eval_imports_only_what_its_run_needs():
    from tests.helpers.fresh import printed_by_fresh_python

    code = (
        "import sys; from dexdash.cli import main; "
        "code = main(['eval', '--agent', 'demo', '--n_rollouts', '1', '--horizon', '2', "
        "'--seed', '0', '--no_progress']); "
        f"print('exit', code, 'torch', 'torch' in sys.modules, 'also:', "
        f"*(m for m in {NOT_IMPORTED_BY_EVAL!r} if m in sys.modules))"
    )
    printed = printed_by_fresh_python(code)
    ran = printed[len(printed) - printed[::-1].index("exit") - 1 :]  # after the stats JSON
    assert ran[:5] == ["exit", "0", "torch", "True", "also:"]
    assert ran[5:] == []


def test_early_stop_ends_the_run_once_decided(capsys):
    code, out, err = run_main(
        capsys, *SIM, "--n_rollouts", "30", "--seed", "1", "--early_stop", '{"target": 0.5}'
    )
    assert code == 0, err
    printed = json.loads(out)
    assert printed["Num_Episode"] == 8
    assert printed["Early_Stop"]["decided"] == "above"
    assert printed["Early_Stop"]["episodes_saved"] == 22


def test_without_seed_a_fresh_one_is_reported(capsys):
    code, out, err = run_main(capsys, *SIM, "--n_rollouts", "1", "--horizon", "2")
    assert code == 0, err
    assert "dexdash: seed " in err and "to repeat" in err
    assert json.loads(out)["Num_Episode"] == 1


def test_with_workers_this_process_renders_on_one_thread(capsys, monkeypatch):
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    code, _, err = run_main(capsys, *SIM, "--n_rollouts", "2", "--horizon", "2", "--seed", "0")
    assert code == 0, err
    assert "LP_NUM_THREADS" not in os.environ  # one worker: Mesa's own default
    code, _, err = run_main(
        capsys, *SIM, "--n_rollouts", "2", "--horizon", "2", "--seed", "0", "--workers", "2"
    )
    assert code == 0, err
    assert os.environ["LP_NUM_THREADS"] == "1"
    monkeypatch.setenv("LP_NUM_THREADS", "3")  # a user's setting stands
    code, _, err = run_main(
        capsys, *SIM, "--n_rollouts", "2", "--horizon", "2", "--seed", "0", "--workers", "2"
    )
    assert code == 0, err
    assert os.environ["LP_NUM_THREADS"] == "3"


def test_hz_prints_the_rate_and_warns_when_slow(capsys, tmp_path):
    code, out, err = run_main(capsys, *SIM, "--horizon", "10", "--hz", "1e6", "--seed", "0")
    assert code == 0, err
    assert json.loads(out)["Below_Threshold"] is True
    assert "dexdash: warning: the policy computes" in err and "below the 1e+06 Hz" in err
    code, out, err = run_main(capsys, *SIM, "--horizon", "10", "--hz", "0.5", "--seed", "0")
    assert code == 0 and "warning" not in err
    assert json.loads(out)["Action_Rate_Hz"] > 0.5


def test_broken_checkpoint_writes_the_traceback_and_fails(tmp_path):
    broken = tmp_path / "broken.pth"
    broken.write_bytes(b"\x00garbage")
    error = tmp_path / "error.txt"
    result = run_cli("--agent", str(broken), "--error_path", str(error), "--seed", "0")
    assert result.returncode != 0
    assert "not a torch checkpoint file" in result.stderr
    text = error.read_text()
    assert text.startswith("Traceback (most recent call last)")
    assert "CheckpointError" in text and str(broken) in text


def test_real_robot_with_scripted_stdin_answers(tmp_path):
    stats_path, dataset = tmp_path / "stats.json", tmp_path / "real.hdf5"
    answers = "\n".join(["", "stop after 3", "y", "y", "n"]) + "\n"
    result = run_cli(
        *SIM,
        "--env_kwargs",
        '{"real": true}',
        "--n_rollouts",
        "2",
        "--horizon",
        "6",
        "--seed",
        "0",
        "--operator_answers",
        "-",
        "--json_path",
        str(stats_path),
        "--dataset_path",
        str(dataset),
        stdin=answers,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["Success_Rate"] == 0.5
    rows = json.loads(stats_path.read_text())["episodes"]
    assert [(r["success"], r["label_source"], r["steps"]) for r in rows] == [
        (True, "operator", 3),
        (False, "operator", 6),
    ]
    with h5py.File(dataset, "r") as f:
        attrs = [dict(f["data"][f"demo_{i}"].attrs) for i in (0, 1)]
    assert [bool(a["success"]) for a in attrs] == [True, False]
    assert {a["label_source"] for a in attrs} == {"operator"}
    assert json.loads(h5py.File(dataset, "r")["data"].attrs["env_args"])["env_kwargs"]["real"]


def test_real_robot_without_a_terminal_fails_at_once(tmp_path):
    start = time.perf_counter()
    result = run_cli(
        *SIM, "--env_kwargs", '{"real": true}', "--dataset_path", str(tmp_path / "d.hdf5")
    )
    assert result.returncode == 2
    assert "a real-robot run needs a terminal or the server" in result.stderr
    assert not (tmp_path / "d.hdf5").exists()
    assert time.perf_counter() - start < 60
