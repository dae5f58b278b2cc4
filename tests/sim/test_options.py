"""Each env's typed kwargs are exactly the kwargs it takes, and refuse bad values by name."""

from __future__ import annotations

import inspect

import pytest
from pydantic import ValidationError

from dexdash.env import check_env_args, env_options
from dexdash.errors import SpecError
from dexdash.robot.real_env import RealBimanualEnv, RealEnvOptions
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.options import SimEnvOptions


def test_the_sim_options_are_the_env_kwargs_with_their_defaults():
    env_class = BimanualEnv
    parameters = {
        name: p.default
        for name, p in inspect.signature(env_class).parameters.items()
        if name != "task"
    }
    fields = env_class.options.model_fields
    assert set(fields) == set(parameters)
    for name, field in fields.items():
        if parameters[name] is not inspect.Parameter.empty:
            assert field.default == parameters[name], name


def test_the_robot_env_takes_its_options_as_kwargs_and_checks_them_by_them():
    parameters = inspect.signature(RealBimanualEnv).parameters
    assert list(parameters) == ["robot", "task", "kwargs"]
    assert parameters["kwargs"].kind is inspect.Parameter.VAR_KEYWORD
    assert RealBimanualEnv.options is RealEnvOptions
    with pytest.raises(ValidationError, match="bogus"):
        RealBimanualEnv("127.0.0.1:1", bogus=1)
    with pytest.raises(ValidationError, match="camera_width"):
        RealBimanualEnv("127.0.0.1:1", camera_width=0)


def test_the_robot_env_is_chosen_by_its_address():
    assert env_options({}) is SimEnvOptions
    assert env_options({"robot": "host:1"}) is RealEnvOptions
    RealEnvOptions.model_validate({"robot": "host:1"})
    with pytest.raises(ValidationError):
        RealEnvOptions.model_validate({"robot": "host:1", "real": False})


def test_check_env_args_names_each_bad_kwarg_and_what_the_env_takes():
    env_args = {"env_name": "lift_box", "type": 10}
    check_env_args({**env_args, "env_kwargs": {"camera_names": ["agentview"], "seed": 3}})
    with pytest.raises(SpecError) as refused:
        check_env_args({**env_args, "env_kwargs": {"camera_width": 0, "bogus": 1}})
    message = str(refused.value)
    assert message.startswith("--env_kwargs: ")
    assert "camera_width: Input should be greater than or equal to 1 (got 0)" in message
    assert (
        "bogus: not a kwarg of this env" in message and "the env takes: hand_convention" in message
    )
    with pytest.raises(SpecError, match="pointcloud_camera"):
        check_env_args({**env_args, "env_kwargs": {"pointcloud_camera": "nope"}})
    with pytest.raises(SpecError, match="robot_visual: Input should be 'meshes' or 'primitive'"):
        check_env_args({**env_args, "env_kwargs": {"robot_visual": "fancy"}})
    check_env_args({**env_args, "env_kwargs": {"robot_visual": "primitive"}})
