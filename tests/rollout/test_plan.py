"""`plan_run`: a run resolved once (env, horizon, seed, mismatch, video), its JSON round trip,
and the env-args check that needs no env."""

from __future__ import annotations

import pytest

from dexdash.contract import DEXDASH_ENV_TYPE
from dexdash.env import check_env_args
from dexdash.errors import SpecError
from dexdash.policy.base import CheckpointInfo
from dexdash.rollout.plan import RunPlan, VideoPlan, plan_run
from dexdash.seeding import derive_seed
from dexdash.sim.tasks import task_type
from dexdash.spec import EvalSpec

ENV_META = {
    "env_name": "lift_box",
    "type": DEXDASH_ENV_TYPE,
    "env_kwargs": {"hand_convention": "dexcap"},
}


def _info(**changes) -> CheckpointInfo:
    values = {
        "source": "model.pth",
        "path": None,
        "algo_name": "bc",
        "env_metadata": ENV_META,
        "obs_keys": ("robot0_eef_pos",),
        "horizon": None,
        **changes,
    }
    return CheckpointInfo(**values)


def test_the_checkpoint_env_with_the_flags_applied():
    spec = EvalSpec(agent="model.pth", env="pick_place", env_kwargs={"camera_height": 64}, seed=4)
    plan = plan_run(spec, _info())
    assert plan.env_args == {
        "env_name": "pick_place",
        "type": DEXDASH_ENV_TYPE,
        "env_kwargs": {
            "robot_visual": "primitive",  # ENV_META was recorded before the meshes
            "hand_convention": "dexcap",
            "camera_height": 64,
        },
    }
    assert plan.task == "pick_place" and not plan.real and plan.env_mismatch is None
    assert plan.seed == 4 and plan.episode_seed(3) == derive_seed(4, 3)
    assert plan.algo_name == "bc" and plan.agent == plan.agent_name == "model.pth"


def test_an_agent_env_recorded_before_the_meshes_keeps_the_primitive_look():
    recorded = {**ENV_META, "env_kwargs": {"robot_visual": "meshes"}}
    assert plan_run(EvalSpec(agent="m.pth"), _info(env_metadata=recorded)).env_args[
        "env_kwargs"
    ] == {"robot_visual": "meshes"}
    old = plan_run(EvalSpec(agent="m.pth"), _info()).env_args["env_kwargs"]
    assert old["robot_visual"] == "primitive"
    asked = EvalSpec(agent="m.pth", env_kwargs={"robot_visual": "meshes"})
    assert plan_run(asked, _info()).env_args["env_kwargs"]["robot_visual"] == "meshes"
    # An agent that names no env gets the env's own default look.
    fresh = plan_run(EvalSpec(agent="m.pth", env="lift_box"), _info(env_metadata=None))
    assert "robot_visual" not in fresh.env_args["env_kwargs"]


def test_the_bundled_demos_run_in_the_look_they_were_trained_in():
    from dexdash.policy.agents.loader import read_agent_info
    from dexdash.policy.agents.ref import DEMO, DEMO_VISION

    looks = {}
    for agent in (DEMO, DEMO_VISION):
        plan = plan_run(EvalSpec(agent=agent), read_agent_info(agent))
        looks[agent] = plan.env_args["env_kwargs"]["robot_visual"]
    # The state demo sees no pixels; the vision demo's clouds were of the primitive robot.
    assert looks == {DEMO: "meshes", DEMO_VISION: "primitive"}


def test_the_horizon_comes_from_the_flag_then_the_checkpoint_then_the_task():
    assert plan_run(EvalSpec(agent="m.pth", horizon=7), _info(horizon=50)).horizon == 7
    assert plan_run(EvalSpec(agent="m.pth"), _info(horizon=50)).horizon == 50
    default = task_type("lift_box").default_horizon
    assert plan_run(EvalSpec(agent="m.pth"), _info()).horizon == default


def test_a_seed_is_drawn_once_when_none_is_given():
    plan = plan_run(EvalSpec(agent="m.pth"), _info())
    assert isinstance(plan.seed, int) and plan.seed >= 0
    assert RunPlan.from_json(plan.to_json()).seed == plan.seed


def test_a_real_robot_run_with_another_env_records_the_mismatch():
    spec = EvalSpec(agent="m.pth", env="pick_place", env_kwargs={"real": True})
    plan = plan_run(spec, _info())
    assert plan.real and plan.env_mismatch == ("pick_place", "lift_box")
    robot = plan_run(EvalSpec(agent="m.pth", robot="127.0.0.1:9"), _info())
    assert robot.real and robot.env_args["env_kwargs"]["robot"] == "127.0.0.1:9"
    sim = plan_run(EvalSpec(agent="m.pth", env="pick_place"), _info())
    assert not sim.real and sim.env_mismatch is None  # the simulator needs no confirmation


def test_video_and_observations():
    spec = EvalSpec(
        agent="m.pth",
        video_path="v.mp4",
        camera_names=("agentview", "top"),
        camera_height=64,
        camera_width=96,
        fps=10.0,
        video_skip=2,
        dataset_obs=True,
    )
    plan = plan_run(spec, _info())
    assert plan.video == VideoPlan(("agentview", "top"), 64, 96, 10.0) and plan.video_skip == 2
    assert not plan.record_obs  # no dataset is written
    assert plan_run(spec, _info(), episode_files=True).record_obs
    assert plan_run(spec.replace(dataset_path="d.hdf5"), _info()).record_obs
    assert plan_run(EvalSpec(agent="m.pth"), _info()).video is None


def test_the_plan_round_trips_through_json_and_ignores_other_keys():
    spec = EvalSpec(
        agent="/srv/uploads/ab_dp.pth", env="pick_place", env_kwargs={"real": True}, seed=9,
        per_episode_video="videos", camera_height=32, camera_width=32, dp_eval_steps=None,
    )  # fmt: skip
    plan = plan_run(spec, _info(), agent_name="upload:ab_dp.pth", episode_files=True)
    stored = {"priority": 3, "workers": None, **plan.to_json()}  # a job's spec
    assert RunPlan.from_json(stored) == plan
    assert stored["agent_name"] == "upload:ab_dp.pth" and stored["video"] is True


def test_a_spec_without_a_plan_is_refused():
    with pytest.raises(SpecError, match="lacks agent, algo_name, env_args, horizon, seed"):
        RunPlan.from_json({"priority": 0})


def test_flags_the_agent_cannot_take():
    with pytest.raises(SpecError, match="--dp_eval_steps only applies to diffusion_policy"):
        plan_run(EvalSpec(agent="m.pth", dp_eval_steps=3), _info())
    with pytest.raises(SpecError, match="does not say which env"):
        plan_run(EvalSpec(agent="expert"), _info(env_metadata=None))
    with pytest.raises(SpecError, match=r"--env_kwargs: .*camera_hieght.*the env takes: "):
        plan_run(EvalSpec(agent="m.pth", env_kwargs={"camera_hieght": 3}), _info())


def test_an_agent_that_gains_nothing_from_batches_runs_one_episode_at_a_time():
    from dexdash.spec import DEFAULT_POLICY_BATCH_SIZE

    spec = EvalSpec(agent="model.pth", n_rollouts=40)
    assert plan_run(spec, _info()).batch_size == DEFAULT_POLICY_BATCH_SIZE
    # what the agent is says so (`info.batched`), whatever its algo_name
    assert plan_run(spec, _info(algo_name="my_script", batched=False)).batch_size == 1
    assert plan_run(spec.replace(batch_size=4), _info(batched=False)).batch_size == 4


def test_env_args_are_checked_against_the_env_that_would_be_built():
    check_env_args({"env_name": "lift_box", "env_kwargs": {"pointcloud": True}})
    with pytest.raises(SpecError, match="connect_timeout_s"):  # the robot env's own kwargs
        check_env_args({"env_name": "lift_box", "env_kwargs": {"connect_timeout_s": 1}})
    check_env_args(
        {"env_name": "lift_box", "env_kwargs": {"robot": "127.0.0.1:9", "connect_timeout_s": 1}}
    )
    with pytest.raises(SpecError, match="not a dexdash env"):
        check_env_args({"env_name": "Lift", "type": 1, "env_kwargs": {}})
