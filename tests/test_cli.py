"""The `dexdash` command line: help, argument errors and error mapping."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dexdash.cli import build_parser, main
from dexdash.sim.tasks import task_names

REPO_ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, script: tuple[str, ...] = ("-m", "dexdash")) -> subprocess.CompletedProcess:
    python_path = [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(python_path)}
    return subprocess.run(
        [sys.executable, *script, *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO_ROOT,
        env=env,
    )


def test_top_level_help_lists_subcommands():
    result = run_cli("--help")
    assert result.returncode == 0, result.stderr
    for command in ("collect", "train", "serve"):
        assert command in result.stdout


@pytest.mark.parametrize(
    ("command", "flags"),
    [
        (
            "collect",
            ["--task", "--n", "--seed", "--out", "--overwrite", "--camera_names", "--no_obs"],
        ),
        (
            "train",
            [
                "--dataset",
                "--algo",
                "--out",
                "--epochs",
                "--seed",
                "--device",
                "--batch_size",
                "--checkpoint_every",
            ],
        ),
        ("serve", ["--host", "--port"]),
    ],
)
def test_subcommand_help(command, flags):
    result = run_cli(command, "--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: dexdash {command}")
    for flag in flags:
        assert flag in result.stdout


def test_no_subcommand_is_an_error():
    result = run_cli()
    assert result.returncode == 2
    assert "required" in result.stderr


def test_unknown_subcommand_lists_valid_ones():
    result = run_cli("nope")
    assert result.returncode == 2
    assert "invalid choice: 'nope'" in result.stderr
    assert "collect" in result.stderr and "train" in result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["collect", "--n", "2", "--seed", "0", "--out", "x.hdf5"], "required: --task"),
        (
            ["collect", "--task", "lift_box", "--n", "0", "--seed", "0", "--out", "x.hdf5"],
            "--n: must be >= 1; got 0",
        ),
        (
            ["collect", "--task", "lift_box", "--n", "two", "--seed", "0", "--out", "x.hdf5"],
            "expected an integer; got 'two'",
        ),
        (
            ["collect", "--task", "lift_box", "--n", "2", "--seed", "-1", "--out", "x.hdf5"],
            "--seed: must be >= 0",
        ),
        (
            [
                "train",
                "--dataset",
                "d.hdf5",
                "--algo",
                "bc_rnn",
                "--out",
                "o",
                "--epochs",
                "1",
                "--seed",
                "0",
            ],
            "invalid choice: 'bc_rnn'",
        ),
        (
            ["train", "--dataset", "d.hdf5", "--algo", "bc", "--out", "o", "--seed", "0"],
            "required: --epochs",
        ),
        (
            [
                "train",
                "--dataset",
                "d.hdf5",
                "--algo",
                "bc",
                "--out",
                "o",
                "--epochs",
                "1",
                "--seed",
                "0",
                "--batch_size",
                "0",
            ],
            "--batch_size: must be >= 1",
        ),
    ],
)
def test_argument_errors(args, message):
    result = run_cli(*args)
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr


def test_argument_errors_exit_in_process(capsys):
    with pytest.raises(SystemExit) as exc_info:
        main(["train", "--algo", "bc"])
    assert exc_info.value.code == 2
    assert "required" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--port", "0"], "argument --port: must be >= 1; got 0"),
        (["--workers", "two"], "argument --workers: expected an integer; got 'two'"),
        (["--min_free_mb", "-1"], "argument --min_free_mb: must be MB >= 0; got -1"),
        (["--min_free_mb", "lots"], "argument --min_free_mb: expected MB (a number); got 'lots'"),
    ],
)
def test_serve_refuses_bad_numbers_naming_what_is_allowed(capsys, flags, message):
    with pytest.raises(SystemExit) as exc_info:
        build_parser().parse_args(["serve", *flags])
    assert exc_info.value.code == 2
    assert message in capsys.readouterr().err


def test_collect_arguments_parse():
    args = build_parser().parse_args(
        ["collect", "--task", "lift_box", "--n", "5", "--seed", "3", "--out", "demos.hdf5"]
    )
    assert (args.task, args.n, args.seed, args.out) == ("lift_box", 5, 3, Path("demos.hdf5"))
    assert args.camera_names == []  # low-dim observations only by default
    assert args.horizon is None and not args.keep_failed
    assert not args.overwrite and not args.no_obs

    args = build_parser().parse_args(
        [
            "collect",
            "--task",
            "pick_place",
            "--n",
            "1",
            "--seed",
            "0",
            "--out",
            "d.hdf5",
            "--overwrite",
            "--no_obs",
            "--camera_names",
            "top",
            "right_wrist",
        ]
    )
    assert args.overwrite and args.no_obs
    assert args.camera_names == ["top", "right_wrist"]


def test_train_arguments_parse():
    base = ["train", "--dataset", "d.hdf5", "--algo", "diffusion_policy", "--out", "runs/a"]
    args = build_parser().parse_args([*base, "--epochs", "2", "--seed", "1"])
    assert args.dataset == Path("d.hdf5") and args.out == Path("runs/a")
    assert (args.algo, args.epochs, args.seed) == ("diffusion_policy", 2, 1)
    assert args.device is None and args.batch_size is None and args.checkpoint_every is None

    args = build_parser().parse_args(
        [
            *base,
            "--epochs",
            "2",
            "--seed",
            "1",
            "--device",
            "cuda:0",
            "--batch_size",
            "8",
            "--checkpoint_every",
            "5",
        ]
    )
    assert (args.device, args.batch_size, args.checkpoint_every) == ("cuda:0", 8, 5)


def test_dexdash_error_becomes_exit_code_2_without_traceback():
    result = run_cli("serve", "--ray_address", "auto")
    assert result.returncode == 2
    assert result.stderr.startswith("dexdash: error: --ray_address 'auto' needs --backend ray")
    assert "Traceback" not in result.stderr
    assert result.stdout == ""


def test_dexdash_error_in_process(capsys):
    assert main(["collect", "--task", "nope", "--n", "1", "--seed", "0", "--out", "x.hdf5"]) == 2
    assert capsys.readouterr().err == (
        f"dexdash: error: unknown task 'nope'; valid: {', '.join(task_names())}\n"
    )


def test_server_script_runs_serve():
    result = run_cli("--ray_address", "auto", script=(str(REPO_ROOT / "server.py"),))
    assert result.returncode == 2
    assert "dexdash: error: --ray_address 'auto' needs --backend ray" in result.stderr


def test_train_settings_it_cannot_train_are_errors_without_traceback(tmp_path):
    from tests.helpers.policies import write_dataset

    dataset = write_dataset(tmp_path / "demos.hdf5")
    common = ["train", "--dataset", str(dataset), "--out", str(tmp_path / "m.pth")]
    common += ["--epochs", "1", "--seed", "0"]
    result = run_cli(*common, "--algo", "diffusion_policy", "--robomimic_version", "0.3")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "robomimic 0.3 has no diffusion_policy" in result.stderr
    result = run_cli(*common, "--algo", "bc", "--robomimic_version", "0.6")
    assert result.returncode == 2 and "invalid choice: '0.6'" in result.stderr
    assert not (tmp_path / "m.pth").exists()


def test_a_commands_parser_imports_what_its_own_flags_need():
    """`dexdash eval` does not import the LeRobot writer (pyarrow) nor the robot agent."""
    from tests.helpers.fresh import printed_by_fresh_python

    code = (
        "import sys; from dexdash.cli import build_parser; "
        "args = build_parser('eval').parse_args(['eval', '--agent', 'expert']); "
        "print(args.agent, 'pyarrow' in sys.modules, 'dexdash.robot.agent' in sys.modules)"
    )
    assert printed_by_fresh_python(code) == ["['expert']", "False", "False"]
