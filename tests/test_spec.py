"""`EvalSpec`: the run_trained_agent.py flags, typed and validated."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dexdash.errors import SpecError
from dexdash.policy.base import CheckpointInfo
from dexdash.sim.tasks import task_names
from dexdash.spec import EvalSpec


def test_defaults_are_run_trained_agents():
    spec = EvalSpec(agent="model.pth")
    assert spec.n_rollouts == 27
    assert spec.horizon is None and spec.env is None and spec.seed is None
    assert spec.video_skip == 5
    assert spec.camera_names == ("agentview",)
    assert (spec.camera_height, spec.camera_width) == (512, 512)
    assert spec.fps == 20.0 and spec.workers == 1
    assert spec.env_kwargs == {}
    assert not (spec.render or spec.dataset_obs or spec.trust_checkpoint or spec.writes_video)


def test_values_are_normalised():
    spec = EvalSpec(
        agent=Path("model.pth"),
        video_path="v.mp4",
        camera_names=["top", "agentview"],
        env_kwargs='{"real": true, "hand_convention": "radians"}',
        fps=30,
    )
    assert spec.agent == "model.pth"
    assert spec.video_path == Path("v.mp4")
    assert spec.camera_names == ("top", "agentview")
    assert spec.env_kwargs == {"real": True, "hand_convention": "radians"}
    assert spec.real_requested and spec.writes_video
    assert isinstance(spec.fps, float)
    assert spec.replace(workers=3).workers == 3


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"agent": ""}, "--agent must be"),
        ({"n_rollouts": 0}, "--n_rollouts must be >= 1; got 0"),
        ({"n_rollouts": 2.5}, "--n_rollouts must be an integer >= 1"),
        ({"n_rollouts": True}, "--n_rollouts must be an integer"),
        ({"horizon": 0}, "--horizon must be >= 1"),
        ({"video_skip": 0}, "--video_skip must be >= 1"),
        ({"workers": 0}, "--workers must be >= 1"),
        ({"fps": 0}, "--fps must be a finite number > 0"),
        ({"fps": float("nan")}, "--fps must be a finite number > 0"),
        ({"fps": "fast"}, "--fps must be a number > 0"),
        ({"hz": -1.0}, "--hz must be a finite number > 0"),
        ({"dp_eval_steps": 0}, "--dp_eval_steps must be >= 1"),
        ({"seed": -1}, "--seed must be >= 0"),
        ({"camera_height": 1}, "--camera_height must be >= 2"),
        ({"camera_names": ["agentview", "nose"]}, "unknown camera(s) 'nose'; valid: agentview"),
        ({"camera_names": []}, "needs at least one camera"),
        (
            {"env": "stack_cubes"},
            f"--env: unknown env 'stack_cubes'; valid: {', '.join(task_names())}",
        ),
        ({"env_kwargs": "{real: true}"}, "--env_kwargs must be a JSON object"),
        ({"env_kwargs": "[1, 2]"}, "--env_kwargs must be a JSON object"),
        ({"env_kwargs": {1: 2}}, "--env_kwargs keys must be str"),
        ({"dataset_obs": "yes"}, "--dataset_obs is a switch"),
        ({"video_path": ""}, "--video_path must be a non-empty path"),
        ({"render": True, "video_path": "v.mp4"}, "--render and --video_path are mutually"),
        ({"render": True, "viser_port": -1}, "--viser_port must be >= 0"),
        (
            {"video_path": "v.mp4", "camera_width": 101},
            "video frames need even sizes (H.264, yuv420p); got --camera_width 101",
        ),
        ({"hz": 20.0, "dataset_path": "d.hdf5"}, "--hz measures the action rate"),
    ],
)
def test_invalid_options_say_what_is_allowed(options, message):
    with pytest.raises(SpecError) as excinfo:
        EvalSpec(**{"agent": "model.pth", **options})
    assert message in str(excinfo.value)


def _info(algo_name: str) -> CheckpointInfo:
    return CheckpointInfo(
        source="model.pth",
        path=None,
        algo_name=algo_name,
        env_metadata=None,
        obs_keys=(),
        horizon=None,
    )


def test_dp_eval_steps_only_for_diffusion_policy():
    spec = EvalSpec(agent="model.pth", dp_eval_steps=10)
    spec.check_agent(_info("diffusion_policy"))
    with pytest.raises(
        SpecError, match=re.escape("only applies to diffusion_policy agents; 'model.pth' is bc")
    ):
        spec.check_agent(_info("bc"))
    EvalSpec(agent="model.pth").check_agent(_info("bc"))


def test_dp_eval_steps_are_for_the_algorithms_of_the_registry_that_take_them(monkeypatch):
    from dataclasses import replace

    from dexdash.policy.algos import ALGOS

    steps = []
    dp = ALGOS["diffusion_policy"]
    monkeypatch.setitem(
        ALGOS, "my_dp", replace(dp, name="my_dp", check_steps=lambda c, n: steps.append(n))
    )
    EvalSpec(agent="model.pth", dp_eval_steps=7).check_agent(_info("my_dp"))
    assert steps == [7]  # the algorithm's own check, not diffusion_policy's by name
    with pytest.raises(
        SpecError, match=re.escape("only applies to diffusion_policy or my_dp agents;")
    ):
        EvalSpec(agent="model.pth", dp_eval_steps=7).check_agent(_info("expert"))
    with pytest.raises(SpecError, match=r"--dp_eval_steps 5000: .*exceed"):
        EvalSpec(agent="model.pth", dp_eval_steps=5000).check_agent(_info("diffusion_policy"))


def test_output_paths_are_checked_before_running(tmp_path):
    EvalSpec(agent="m.pth", video_path=tmp_path / "v.mp4").check_outputs()
    with pytest.raises(SpecError, match=r"parent directory .* does not exist"):
        EvalSpec(agent="m.pth", dataset_path=tmp_path / "nope" / "d.hdf5").check_outputs()
    with pytest.raises(SpecError, match="is a directory; expected a file path"):
        EvalSpec(agent="m.pth", json_path=tmp_path).check_outputs()
    with pytest.raises(SpecError, match="is the dataset the agent replays"):
        EvalSpec(
            agent=f"replay:{tmp_path / 'demos.hdf5'}", dataset_path=tmp_path / "demos.hdf5"
        ).check_outputs()
    (tmp_path / "file").write_text("")
    with pytest.raises(SpecError, match="is a file; expected a directory"):
        EvalSpec(agent="m.pth", per_episode_video=tmp_path / "file").check_outputs()
