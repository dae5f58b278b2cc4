"""Jobs written straight into a store, as the server's submit writes them (no HTTP)."""

from __future__ import annotations

from dexdash.contract import DEXDASH_ENV_TYPE
from dexdash.jobs import EpisodeRow
from dexdash.jobs.records import new_job
from dexdash.jobs.store import Store
from dexdash.rollout.plan import RunPlan

ENV_ARGS = {"env_name": "lift_box", "type": DEXDASH_ENV_TYPE, "env_kwargs": {}}
# Steps of an episode that holds still (about 2 ms each): long enough to act on mid-episode.
LONG_HORIZON = 20_000


def add_job(
    store: Store, agent: str, n: int, *, horizon: int, seed: int = 3, batch_size: int = 1
) -> str:
    plan = RunPlan(
        agent=agent, algo_name=agent, env_args=ENV_ARGS, horizon=horizon, seed=seed,
        n_rollouts=n, batch_size=batch_size,
    )  # fmt: skip
    seeds = [plan.episode_seed(i) for i in range(n)]
    return store.create_job(new_job(plan.to_json(), n_episodes=n, seeds=seeds)).id


def running_episode(store: Store, job_id: str) -> EpisodeRow | None:
    running = store.episodes(job_id, status="running")
    return running[0] if running else None
