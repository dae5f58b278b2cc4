"""Scripted demonstrations written as a robomimic HDF5 dataset (`dexdash collect`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from dexdash.io.hdf5 import DatasetWriter, EpisodeData
from dexdash.seeding import derive_seed
from dexdash.sim.bimanual_env import BimanualEnv

# Steps recorded after the first success, so a learned policy also sees the hold.
HOLD_STEPS_AFTER_SUCCESS = 10


@dataclass(frozen=True)
class CollectResult:
    path: Path
    n_episodes: int
    n_success: int
    demo_names: tuple[str, ...]


def record_expert_episode(
    env: BimanualEnv, *, seed: int, horizon: int, record_obs: bool = True
) -> tuple[EpisodeData, bool]:
    """One expert episode from `reset()` with `seed`, as robomimic demo arrays: it goes on
    `HOLD_STEPS_AFTER_SUCCESS` steps past the first success (or to the horizon)."""
    # The episode loop is the rollout layer's; the simulator does not import it at load.
    from dexdash.policy.agents.expert import ExpertAgent
    from dexdash.rollout.episode import BatchEpisode, EpisodeEnd, Loop, run_rows

    loop = Loop(
        horizon=horizon,
        record_obs=record_obs,
        end=EpisodeEnd(hold_steps=HOLD_STEPS_AFTER_SUCCESS, on_done=False),
    )
    (result,) = run_rows([env], ExpertAgent().bind(env), [BatchEpisode(0, seed)], loop)
    success = result.stats.success
    episode = result.trajectory.to_episode_data({"seed": seed, "success": success})
    return episode, success


def collect_demos(
    *,
    task: str,
    n: int,
    seed: int,
    out: Path,
    overwrite: bool = False,
    objects: str = "train",
    camera_names: Sequence[str] = (),
    camera_height: int = 84,
    camera_width: int = 84,
    pointcloud: bool = False,
    pointcloud_points: int = 10000,
    pointcloud_camera: str = "agentview",
    record_obs: bool = True,
    horizon: int | None = None,
    keep_failed: bool = False,
    progress: bool = True,
) -> CollectResult:
    """Run the scripted expert for `n` episodes and write the successful ones to `out`.

    Episode i is seeded with `derive_seed(seed, i)` and written as `demo_i`; failed episodes
    are written too when `keep_failed`. Masks `train` / `valid` split the demos 90 / 10.
    `camera_names` are recorded as `obs/<camera>_image` (uint8, camera_height x
    camera_width x 3; robomimic's image policies train on 84 x 84), `pointcloud` as
    `obs/pointcloud` (pointcloud_points x 6 float32, world xyz + rgb, DexCap's 10000 by
    default) from `pointcloud_camera`. `objects` is the object set of a task that has
    several (`dexdash.contract.OBJECT_SETS`).
    """
    env = BimanualEnv(
        task,
        objects=objects,
        camera_names=camera_names,
        camera_height=camera_height,
        camera_width=camera_width,
        pointcloud=pointcloud,
        pointcloud_points=pointcloud_points,
        pointcloud_camera=pointcloud_camera,
    )
    horizon = env.task.default_horizon if horizon is None else horizon
    written: list[str] = []
    n_success = 0
    with DatasetWriter(out, env_args=env.serialize(), overwrite=overwrite) as writer:
        bar = tqdm(range(n), desc=f"collect {task}", unit="demo", disable=not progress)
        for i in bar:
            episode, success = record_expert_episode(
                env, seed=derive_seed(seed, i), horizon=horizon, record_obs=record_obs
            )
            n_success += success
            if success or keep_failed:
                written.append(writer.write_episode(i, episode))
            bar.set_postfix(success=f"{n_success}/{i + 1}")
        n_valid = len(written) // 10
        writer.write_mask("train", written[: len(written) - n_valid])
        writer.write_mask("valid", written[len(written) - n_valid :])
    env.close()
    return CollectResult(Path(out), n, n_success, tuple(written))
