"""Episodes in lockstep: `run_batch(envs, policy, episodes, horizon=...)`, B envs and one
policy call per control step for all of them (the episode loop, `dexdash.rollout.episode`,
whose docstring says how rows restart and stay in phase).

With `sim_threads` > 1 the rows' env steps of a control step run on that many threads (a
MuJoCo step releases the GIL, and every row has its own model and data; not for envs whose
step renders observations, whose GL context is this thread's). A worker that has the
machine's cores to itself (one worker, a GPU policy) so spreads the physics of its rows
over them; the results are the same bit for bit, whatever the count.

What holds against running the same episodes one at a time (`run_episode`): episode `i`
gets its seed for the env and for the policy's noise whichever row it runs in, so its env
seed, initial state and first observation are identical, and a deterministic policy (the
expert, a replay) acts identically; a network's actions agree to float tolerance (a batched
matmul is not bitwise the batch-1 one), and from there the trajectories may drift apart as
any two float-different runs do. Per-row timing is lockstep timing: an episode's policy
latency is the batched call it waited for, its time and control rate include the other
rows' steps. Simulated episodes only: a real robot runs one episode at a time.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import TYPE_CHECKING

from dexdash.errors import SpecError
from dexdash.policy.base import RowRestartPolicy
from dexdash.rollout.episode import BatchEpisode, Loop, run_rows
from dexdash.rollout.results import EpisodeResult
from dexdash.rollout.stepping import step_threads

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.policy.base import Policy
    from dexdash.rollout.timing import TimingModel

__all__ = ["SIM_THREADS_ENV", "BatchEpisode", "run_batch", "sim_threads_for", "step_threads"]


SIM_THREADS_ENV = "DEXDASH_SIM_THREADS"


def sim_threads_for(processes: int, *, cores: float | None = None) -> int:
    """Threads for the env steps of a batch in each of `processes` processes that share
    `cores` (default: this machine's usable cores; a Ray actor passes the CPUs it was
    given), at least one; `$DEXDASH_SIM_THREADS` sets the number (as `OMP_NUM_THREADS` does
    for OpenMP), e.g. 1 to leave cores to other work."""
    import os

    given = os.environ.get(SIM_THREADS_ENV, "").strip()
    if given:
        if not given.isdigit() or int(given) < 1:
            raise SpecError(f"${SIM_THREADS_ENV} must be an integer >= 1; got {given!r}")
        return int(given)
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
    return max(1, int(cores) // max(1, processes))


def run_batch(
    envs: Sequence[Env],
    policy: Policy,
    episodes: Iterable[BatchEpisode],
    *,
    horizon: int,
    video_skip: int = 5,
    record_obs: bool = False,
    sim_threads: int = 1,
    timing: TimingModel | None = None,
) -> Iterator[EpisodeResult]:
    """Run `episodes` over the rows of `envs` in lockstep (see the module docstring); yield
    each result as its episode ends. `policy` is bound to `envs` (one row each) and must be
    a `RowRestartPolicy`; `sim_threads` step the rows' envs; `timing` is what the policy's
    thinking costs (`dexdash.rollout.timing`). An exception from a hook (a
    cancel, a stop) ends the whole batch: every running episode's `after_episode` hooks
    and `done` are told first."""
    if not isinstance(policy, RowRestartPolicy):
        raise SpecError(
            f"{type(policy).__name__} cannot start a new episode in one row of a batch "
            "(no restart_row): run it with --batch_size 1"
        )
    if any(env.real for env in envs):
        raise SpecError("a real robot runs one episode at a time: use --batch_size 1")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be an int >= 1; got {horizon!r}")
    if isinstance(video_skip, bool) or not isinstance(video_skip, int) or video_skip < 1:
        raise ValueError(f"video_skip must be an int >= 1; got {video_skip!r}")
    if isinstance(sim_threads, bool) or not isinstance(sim_threads, int) or sim_threads < 1:
        raise ValueError(f"sim_threads must be an int >= 1; got {sim_threads!r}")
    loop = Loop(horizon=horizon, video_skip=video_skip, record_obs=record_obs, timing=timing)
    with step_threads(envs, sim_threads) as threads:
        yield from run_rows(envs, policy, episodes, loop, threads=threads)
