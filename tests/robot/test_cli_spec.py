"""`dexdash robot-agent`'s command line, and `--robot` in the spec, env args and env factory."""

from __future__ import annotations

import subprocess

import pytest

from dexdash.env import make_env
from dexdash.errors import SpecError
from dexdash.policy.base import CheckpointInfo
from dexdash.robot.cameras import open_cameras
from dexdash.robot.errors import CameraError
from dexdash.rollout.plan import resolve_env_args
from dexdash.sim import BimanualEnv, task_names
from dexdash.spec import EvalSpec
from tests.helpers.robot import run_dexdash


def run_agent_cli(*args: str) -> subprocess.CompletedProcess:
    return run_dexdash("robot-agent", *args, timeout_s=60)


def test_help_lists_the_agent_flags():
    result = run_agent_cli("--help")
    assert result.returncode == 0 and result.stdout.startswith("usage: dexdash robot-agent")
    for flag in (
        "--driver", "--host", "--port", "--hz", "--task", "--latency_s", "--obs_noise",
        "--deadline_s", "--heartbeat_timeout_s", "--limits", "--driver_config",
        "--camera_source", "--cameras", "--camera_latency_s", "--realsense_serial",
        "--camera_extrinsics", "--cloud_workspace",
    ):  # fmt: skip
        assert flag in result.stdout
    assert "{sim,deoxys_leap}" in result.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--driver", "deoxys_leap"), "dexdash: error: the deoxys_leap driver needs Deoxys"),
        (("--driver", "sim", "--driver_config", "x.json"), "--driver_config is for --driver"),
        (("--driver", "deoxys_leap", "--latency_s", "0.3"), "are for --driver sim"),
        (("--driver", "sim", "--latency_s", "-1"), "latency_s must be a number >= 0"),
        (
            ("--driver", "sim", "--task", "nope"),
            f"unknown task 'nope'; valid: {', '.join(task_names())}",
        ),
        (("--driver", "sim", "--limits", "/nonexistent.json"), "No such file"),
        (("--driver", "gripper"), "invalid choice: 'gripper'"),
        (("--driver", "sim", "--camera_source", "webcam"), "invalid choice: 'webcam'"),
        (
            ("--driver", "sim", "--camera_source", "realsense"),
            "--camera_source realsense needs --camera_extrinsics FILE",
        ),
        (
            ("--driver", "sim", "--realsense_serial", "f1234"),
            "--realsense_serial and --camera_extrinsics are for --camera_source realsense",
        ),
        (
            ("--driver", "sim", "--camera_source", "none", "--camera_latency_s", "0.1"),
            "--camera_latency_s is for --camera_source sim",
        ),
        (("--driver", "sim", "--camera_latency_s", "-1"), "camera latency_s must be a number >= 0"),
        (
            ("--driver", "sim", "--cameras", "agentview,nope"),
            "unknown camera 'nope'; valid: agentview, top, right_wrist, left_wrist",
        ),
        (
            ("--driver", "sim", "--camera_source", "realsense", "--cameras", "chest"),
            "unknown camera 'chest'; valid: agentview, top",
        ),
        (
            ("--driver", "sim", "--camera_source", "realsense", "--cameras", "top,agentview"),
            "--camera_source realsense serves one camera",
        ),
        (("--driver", "sim", "--cloud_workspace", "0,0"), "expected six numbers LO_X,LO_Y"),
        (("--driver", "sim", "--cloud_workspace", "1,0,0,0,1,1"), "workspace box needs lo < hi"),
    ],
)
def test_agent_usage_errors_say_what_is_wrong(args, message):
    result = run_agent_cli(*args)
    assert result.returncode == 2
    assert message in result.stderr


def test_the_robot_flag_is_validated_and_means_real():
    spec = EvalSpec(agent="expert", robot=" 10.0.0.2:8765")
    assert spec.robot == "10.0.0.2:8765" and spec.real_requested
    assert EvalSpec(agent="expert").robot is None
    with pytest.raises(SpecError, match="--robot: a robot address is HOST:PORT"):
        EvalSpec(agent="expert", robot="10.0.0.2")
    with pytest.raises(SpecError, match='drives a real robot; drop "real": false'):
        EvalSpec(agent="expert", robot="10.0.0.2:8765", env_kwargs={"real": False})


def test_the_robot_joins_the_env_args():
    info = CheckpointInfo(
        source="ckpt",
        path=None,
        algo_name="bc",
        env_metadata={
            "env_name": "lift_box",
            "env_kwargs": {"real": False, "camera_names": [], "robot_visual": "meshes"},
        },
        obs_keys=(),
        horizon=None,
    )
    spec = EvalSpec(agent="ckpt", robot="127.0.0.1:8765")
    kwargs = resolve_env_args(spec, info)["env_kwargs"]
    assert kwargs == {
        "real": True,
        "camera_names": [],
        "robot_visual": "meshes",
        "robot": "127.0.0.1:8765",
    }
    assert "robot" not in resolve_env_args(EvalSpec(agent="ckpt"), info)["env_kwargs"]


def test_make_env_without_a_robot_is_the_simulator():
    env = make_env("lift_box", robot=None)
    assert isinstance(env, BimanualEnv)
    env.close()


def test_sim_cameras_need_a_driver_with_a_scene():
    class Hardware:  # the deoxys_leap driver's shape: no MuJoCo scene to render
        name = "deoxys_leap"

    with pytest.raises(CameraError, match="the deoxys_leap driver has none"):
        open_cameras("sim", driver=Hardware())
    assert open_cameras("none", driver=Hardware()) == []
