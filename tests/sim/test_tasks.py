"""The task registry: a task file put in `dexdash.sim.tasks` is found, built into an env and
stepped with its expert; unknown names and clashes are errors that list the choices."""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

import numpy as np
import pytest

import dexdash.sim.tasks as tasks
from dexdash.contract import OBS_OBJECT_POS, OBS_OBJECT_QUAT
from dexdash.env import make_env
from dexdash.errors import DexdashError, UnknownNameError
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.tasks import make_expert, make_task, task_names, task_type, task_types
from dexdash.sim.workcell import TABLE_TOP_Z_M

# A whole task file: a ball resting on the table, and an expert that holds the palms still.
BALL_TASK = '''
"""`{name}`: a ball on the table; success while it rests there."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco

from dexdash.sim.tasks.base import FreeBody, Task
from dexdash.sim.workcell import TABLE_TOP_Z_M, world_geom_kw


@dataclass
class Ball(Task):
    name: ClassVar[str] = "{name}"
    description: ClassVar[str] = "A ball rests on the table."
    default_horizon: ClassVar[int] = 7
    radius_m: float = 0.03

    def add_objects(self, spec):
        body = spec.worldbody.add_body(name="ball", pos=[0.5, 0, TABLE_TOP_Z_M + self.radius_m])
        body.add_freejoint(name="ball_joint")
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[self.radius_m, 0, 0],
            mass=0.05,
            **world_geom_kw([0.2, 0.4, 0.9, 1]),
        )

    def bind(self, model):
        self._ball = FreeBody.bind(model, "ball_joint")

    def sample(self, rng, model, data):
        pos = (rng.uniform(0.45, 0.55), rng.uniform(-0.1, 0.1), TABLE_TOP_Z_M + self.radius_m)
        self._ball.place(data, pos, yaw_rad=0.0)

    def object_obs(self, data):
        return self._ball.obs(data)

    def is_success(self, data):
        return bool(self._ball.pos(data)[2] < TABLE_TOP_Z_M + 2 * self.radius_m)
'''

HOLD_EXPERT = """

    def expert(self, env):
        return HoldStill(env)


class HoldStill:
    def __init__(self, env):
        self.env = env

    def start_episode(self):
        self.action = self.env.hold_action()

    def __call__(self, obs):
        return self.action
"""


@pytest.fixture
def task_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A folder on the tasks package's path: a module written there is a task file."""
    monkeypatch.setattr(tasks, "__path__", [*tasks.__path__, str(tmp_path)])
    yield tmp_path
    for path in tmp_path.glob("*.py"):
        sys.modules.pop(f"{tasks.__name__}.{path.stem}", None)


def write_task(folder: Path, module: str, source: str) -> None:
    (folder / f"{module}.py").write_text(source)
    importlib.invalidate_caches()


def test_the_tasks_of_the_package_are_found_without_building_a_model():
    assert task_names() == tuple(sorted(task_names()))
    assert {"lift_box", "pick_place"} <= set(task_names())
    assert task_type("lift_box").default_horizon == 200
    assert all(cls.name == name for name, cls in task_types().items())
    assert all(cls.description.endswith(".") for cls in task_types().values())


def test_a_task_without_a_description_is_refused(task_dir):
    described = '    description: ClassVar[str] = "A ball rests on the table."\n'
    write_task(task_dir, "mute", BALL_TASK.format(name="mute").replace(described, ""))
    with pytest.raises(DexdashError, match="has no `description`"):
        task_types()


def test_a_task_file_added_to_the_package_is_a_task_that_runs(task_dir, monkeypatch):
    write_task(task_dir, "resting_ball", BALL_TASK.format(name="resting_ball") + HOLD_EXPERT)
    assert "resting_ball" in task_names()
    assert task_type("resting_ball").__module__ == "dexdash.sim.tasks.resting_ball"

    env = make_env("resting_ball", seed=0)
    assert isinstance(env, BimanualEnv) and env.serialize()["env_name"] == "resting_ball"
    expert = make_expert(env)
    obs = env.reset()
    start = obs[OBS_OBJECT_POS].copy()
    assert TABLE_TOP_Z_M < start[2] < TABLE_TOP_Z_M + 0.1
    assert obs[OBS_OBJECT_QUAT].shape == (4,)
    expert.start_episode()
    for _ in range(env.task.default_horizon):
        obs, reward, done, _ = env.step(expert(obs))
    assert done and reward == 1.0
    np.testing.assert_allclose(obs[OBS_OBJECT_POS], start, atol=5e-3)  # it stayed put
    env.close()

    monkeypatch.undo()
    assert "resting_ball" not in task_names()


def test_an_unknown_task_lists_the_tasks():
    valid = re.escape(", ".join(task_names()))
    with pytest.raises(UnknownNameError, match=f"unknown task 'stack_cubes'; valid: {valid}$"):
        make_task("stack_cubes")


def test_an_unknown_task_lists_a_task_file_added_to_the_package(task_dir):
    write_task(task_dir, "resting_ball", BALL_TASK.format(name="resting_ball"))
    assert "resting_ball" in task_names()
    with pytest.raises(UnknownNameError, match=f"valid: {re.escape(', '.join(task_names()))}$"):
        make_task("stack_cubes")


def test_a_task_without_an_expert_says_which_tasks_have_one(task_dir):
    write_task(task_dir, "resting_ball", BALL_TASK.format(name="resting_ball"))
    with_expert = ", ".join(name for name, cls in task_types().items() if cls.has_expert())
    env = BimanualEnv("resting_ball")
    with pytest.raises(
        UnknownNameError,
        match=f"unknown task with a scripted expert 'resting_ball'; valid: {with_expert}$",
    ):
        make_expert(env)
    env.close()


def test_two_tasks_of_one_name_are_refused(task_dir):
    write_task(task_dir, "another_lift", BALL_TASK.format(name="lift_box"))
    with pytest.raises(DexdashError, match=r"task name 'lift_box' is taken twice: by .*LiftBox"):
        task_names()
