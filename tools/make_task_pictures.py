"""Render the docs' task pictures: `docs/images/tasks/<task>.png`, three agentview frames of
the task's scripted expert (seed 0) side by side: the start, the middle and the end.

Run from the repository root: `MUJOCO_GL=egl python tools/make_task_pictures.py [TASK ...]`
(every task by default).
"""

from __future__ import annotations

import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.tasks import make_expert, task_names

OUT = Path("docs/images/tasks")
SIZE = 360  # pixels, each frame square


def frames(task: str) -> list[np.ndarray]:
    """The expert's episode on seed 0: agentview at its start, middle and end (the end is
    the first step it succeeds, or the horizon)."""
    env = BimanualEnv(task, seed=0)
    expert = make_expert(env)
    obs = env.reset()
    expert.start_episode()
    shots = [env.render(camera_name="agentview", height=SIZE, width=SIZE)]
    states = []
    for _ in range(env.task.default_horizon):
        obs, _, _, _ = env.step(expert(obs))
        states.append(env.get_state())
        if env.is_success()["task"]:
            break
    for state in (states[len(states) // 2], states[-1]):
        env.reset_to(state)
        shots.append(env.render(camera_name="agentview", height=SIZE, width=SIZE))
    env.close()
    return shots


def main(tasks: list[str]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for task in tasks or task_names():
        path = OUT / f"{task}.png"
        iio.imwrite(path, np.concatenate(frames(task), axis=1))
        print(path)


if __name__ == "__main__":
    main(sys.argv[1:])
