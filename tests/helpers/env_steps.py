"""Seeded steps of the sim env, recorded once and compared ever after, bit for bit.

`record_case(name)` builds the env of case `name` (`CASES`: every task, a perturbed env, the
radians hand convention, a real-robot stand-in), runs two seeded episodes of its scripted
expert with noise added to its actions (in the first, every few steps an action far outside
the workspace and the hand's range, so that clipping is exercised; lift_box and sponge_pick
run until their expert succeeds) and returns, per step, one digest of what the env gave
back (the state before and after, the action, the observation, `hold_action()` and the
observation `reset_to` gives for the state) and its outcome: reward, done, info's success
and clipped counts, `is_success()`.
`tests/fixtures/golden/make_env_steps.py` saved them (`env_steps.json`);
`tests/sim/test_env_steps.py` runs them again and compares: a change to how the env steps
must not change what it gives back.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.tasks import make_expert, task_names

# Small on purpose: every case runs in about a second on two cores.
STEPS = 40
SEEDS = (3, 11)
FAR_EVERY = 9  # every this many steps of the first episode an action far out of range
NOISE_STD = 0.003
# Steps per episode where the default does not reach success.
STEPS_OF = {"lift_box": 75, "sponge_pick": 100}

CASES: dict[str, dict[str, Any]] = {
    **{task: {"task": task} for task in task_names()},
    "lift_box_perturbed": {
        "task": "lift_box",
        "perturb": {"object_pose_scale": 1.5, "object_mass_scale": 2.0, "distractors": 2},
    },
    "pick_place_radians": {"task": "pick_place", "hand_convention": "radians"},
    "lift_box_real": {"task": "lift_box", "real": True},
}


def _update(h: Any, value: Any) -> None:
    """Add an array, or a dict of arrays by sorted key (keys included), to hash `h`."""
    if isinstance(value, dict):
        for key in sorted(value):
            h.update(key.encode())
            _update(h, value[key])
        return
    arr = np.asarray(value)
    h.update(str((arr.dtype.str, arr.shape)).encode())
    h.update(np.ascontiguousarray(arr).tobytes())


def digest(*values: Any) -> str:
    """The first 16 hex digits of the SHA-256 of `values` (arrays or dicts of arrays)."""
    h = hashlib.sha256()
    for value in values:
        _update(h, value)
    return h.hexdigest()[:16]


def _action(
    expert_action: np.ndarray, rng: np.random.Generator, step: int, far: bool
) -> np.ndarray:
    action = expert_action + rng.normal(scale=NOISE_STD, size=expert_action.shape)
    if far and step % FAR_EVERY == FAR_EVERY - 1:
        action[:3] += (0.0, -2.0, 1.5)  # right palm out of the workspace
        action[14:30] += 3.0  # the hands past their joint limits
        action[30:46] -= 3.0
        action[3:6] = 0.0  # left palm at the world origin, below the table
        action[6:10] = (0.0, 0.0, 0.0, 3.0)  # right quaternion of norm 3
    return action


def record_case(name: str) -> list[list[Any]]:
    """The steps of case `name` (one of `CASES`): per step `[digest, reward, done, success,
    clipped_workspace, clipped_hand, is_success]`, each episode after one `[digest]` of its
    reset's observation and state."""
    kwargs = dict(CASES[name])
    task = kwargs.pop("task")
    env = BimanualEnv(task, seed=SEEDS[0], **kwargs)
    expert = make_expert(env)
    out: list[list[Any]] = []
    for k, seed in enumerate(SEEDS):
        rng = np.random.default_rng([seed, 7])
        env.seed(seed)
        obs = env.reset()
        expert.start_episode()
        out.append([digest(obs, env.get_state()["states"])])
        for step in range(STEPS_OF.get(name, STEPS)):
            before = env.get_state()["states"]
            action = _action(np.asarray(expert(obs)), rng, step, far=k == 0)
            obs, reward, done, info = env.step(action)
            after = env.get_state()
            restored = env.reset_to(after) if step % 10 == 5 else {}
            values = (before, action, obs, after["states"], restored, env.hold_action())
            out.append(
                [
                    digest(*values),
                    float(reward),
                    bool(done),
                    bool(info["success"]),
                    int(info["clipped_workspace"]),
                    int(info["clipped_hand"]),
                    bool(env.is_success()["task"]),
                ]
            )
    env.close()
    return out
