"""What every policy offers the rollout code, and what a loaded agent says about itself.

Episodes and batches: `start_episode(n)` starts `n` episodes that run in lockstep, one batch
row each. Row `i` of every later `act_batch` call is episode `i`'s observation stream, and its
history (observation frames, queued actions) is kept apart from the other rows. `__call__` is
the `n == 1` case. A row whose episode has ended early keeps being fed (its last observation
will do) and its actions are ignored until the caller starts the next batch with
`start_episode`. `seeds`, when given (one per row), makes each row's sampling noise come from
its own generator, so a row acts the same whether it runs alone or in a batch.
`restart_row(row, index=, seed=)` (a `RowRestartPolicy`, as every dexdash policy is) starts
a new episode in one row while the others go on: batched evaluation refills a row the moment
its episode ends.

A policy with `concurrent_rows = True` (the diffusion and LeRobot policies) may be called
for disjoint rows from two threads at once, one call running its network and the other not
(`act_rows`, `restart_row`, `queued_actions`): batched evaluation then runs one group's
forward beside another group's env steps (`dexdash.rollout.lanes`).

Policies that need the simulator (the scripted expert) are `EnvBoundPolicy`: call
`bind_policy(policy, env)` before the first episode; for every other policy it returns the
policy itself.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.errors import CheckpointError

if TYPE_CHECKING:
    from dexdash.policy.checkpoint.file import Checkpoint

Observation = Mapping[str, np.ndarray]


@runtime_checkable
class Policy(Protocol):
    """Maps observations to 46-dim actions, one stream per batch row."""

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        """Forget all history and start `n` episodes (batch rows)."""
        ...

    def __call__(self, obs: Observation) -> np.ndarray:
        """The action (46,) for one observation (requires `n == 1`)."""
        ...

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        """The actions (B, 46) for one observation per row (`B == n`)."""
        ...


@runtime_checkable
class RowRestartPolicy(Protocol):
    """A policy whose rows can start new episodes one at a time (batched evaluation)."""

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        """Start episode `index` with `seed` in batch row `row` of the current batch: its
        history and queued actions are dropped, its noise restarts from `seed` (as
        `start_episode(seeds=[seed])` would for that row); the other rows go on."""
        ...


@runtime_checkable
class ChunkedPolicy(Protocol):
    """A policy that predicts chunks of actions and acts from a queue (a diffusion policy):
    it runs its network only on a step where some row's queue is empty."""

    def queued_actions(self, row: int) -> int:
        """How many actions row `row` has queued (0: its next call runs the network)."""
        ...

    def take_queued(self, row: int) -> list[np.ndarray]:
        """Row `row`'s queued actions, in order, taken off its queue (its next call runs
        the network): what a robot executes while the next chunk is computed."""
        ...


@runtime_checkable
class RowSubsetPolicy(Protocol):
    """A policy that acts for some of its rows at a time (a policy server batches the
    requests that arrive together, whichever rows they come from)."""

    def act_rows(self, rows: Sequence[int], obs_list: Sequence[Observation]) -> np.ndarray:
        """The actions (len(rows), 46) of `rows` (distinct), one observation each; the
        other rows' histories and queues are untouched. `act_batch(obs)` is
        `act_rows(range(n), obs)`."""
        ...


def check_rows(
    kind: str, n: int, rows: Sequence[int], obs_list: Sequence[Observation]
) -> list[int]:
    """`rows` as a list of distinct rows of the `n` started episodes, one observation each."""
    checked = [check_row(kind, n, r) for r in rows]
    if len(set(checked)) != len(checked):
        raise ValueError(f"{kind}.act_rows: rows must be distinct; got {list(rows)}")
    if isinstance(obs_list, Mapping) or len(obs_list) != len(checked):
        raise ValueError(f"{kind}.act_rows: give one observation dict per row ({len(checked)})")
    return checked


def check_row(kind: str, n: int, row: int) -> int:
    """`row` as an int, or ValueError unless it is a row of the `n` started episodes."""
    if isinstance(row, bool) or not isinstance(row, int) or not 0 <= row < n:
        raise ValueError(f"{kind}.restart_row: row must be an int in [0, {n}); got {row!r}")
    return row


@runtime_checkable
class EnvBoundPolicy(Protocol):
    """A policy that must be attached to the env (or envs, one per row) it acts in."""

    def bind(self, env: Any) -> Policy:
        """The policy acting in `env`, or in `envs[i]` for row `i` when given a sequence."""
        ...


@runtime_checkable
class IndexedPolicy(Protocol):
    """A policy whose episode is fixed by the episode's index (a replay plays demo `i` in
    episode `i`, whichever process runs it)."""

    def seek_episode(self, index: int) -> None:
        """Make the next `start_episode` start episode `index`."""
        ...


def bind_policy(policy: Policy, env: Any) -> Policy:
    """`policy.bind(env)` for an `EnvBoundPolicy`, else `policy` unchanged."""
    if isinstance(policy, EnvBoundPolicy):
        return policy.bind(env)
    return policy


def check_batch(kind: str, n: int, obs_list: Sequence[Observation]) -> None:
    """Raise ValueError unless `obs_list` holds one observation per started episode."""
    if isinstance(obs_list, Mapping):
        raise ValueError(f"{kind}.act_batch takes a list of observation dicts, not one dict")
    if len(obs_list) != n:
        raise ValueError(
            f"{kind}.act_batch got {len(obs_list)} observations; "
            f"start_episode(n={n}) started {n} episode(s)"
        )


def check_seeds(n: int, seeds: Sequence[int] | None) -> list[int] | None:
    """Validate `start_episode` arguments; the seeds as a list, or None."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"start_episode(n={n!r}): n must be an int >= 1")
    if seeds is None:
        return None
    seeds = [int(s) for s in seeds]
    if len(seeds) != n:
        raise ValueError(f"start_episode(n={n}) got {len(seeds)} seeds; give one per episode")
    return seeds


@dataclass(frozen=True)
class CheckpointInfo:
    """What a loaded agent is: where it came from, its algorithm and what it expects.

    `path` is the local file (None for `expert`); `source` is the agent string as given
    (a path, URL, `hf://...`, `replay:...` or `expert`). `env_metadata` is robomimic's
    `{"env_name", "type", "env_kwargs"}` (None when the agent does not know its env).
    `horizon` is `experiment.rollout.horizon` from the config, or None. `max_episodes`
    bounds the episodes it can run (a replay's demo count; None: no bound).
    """

    source: str
    path: Path | None
    algo_name: str
    env_metadata: dict[str, Any] | None
    obs_keys: tuple[str, ...]
    horizon: int | None
    config: dict[str, Any] = field(default_factory=dict)
    shape_metadata: dict[str, Any] = field(default_factory=dict)
    action_dim: int = ACTION_DIM
    max_episodes: int | None = None  # the most episodes it can run (a replay: its demos)
    # Whether its episodes gain from running in batches (a network's forward does; the
    # expert's and a replay's actions cost nothing to compute).
    batched: bool = True


def validate_for_env(
    checkpoint: Checkpoint | CheckpointInfo,
    available_obs_keys: Iterable[str] | Mapping[str, Any],
) -> None:
    """Raise CheckpointError unless the env provides every obs key the policy reads.

    `available_obs_keys` is the env's keys, or a mapping key -> shape (or key -> an example
    observation array); with a mapping the flat sizes are checked against the checkpoint's
    `shape_metadata` too.
    """
    where = checkpoint.path if checkpoint.path is not None else getattr(checkpoint, "source", "")
    available = dict(available_obs_keys) if isinstance(available_obs_keys, Mapping) else None
    names = list(available) if available is not None else list(available_obs_keys)
    missing = [k for k in checkpoint.obs_keys if k not in names]
    if missing:
        raise CheckpointError(
            where,
            f"needs obs key(s) the env does not provide: {', '.join(missing)}; "
            f"the env provides: {', '.join(sorted(names)) or '(none)'}",
        )
    if available is None:
        return
    shapes = checkpoint.shape_metadata.get("all_shapes") or {}
    wrong = []
    for key in checkpoint.obs_keys:
        if key in shapes and available[key] is not None:
            want = math.prod(int(d) for d in shapes[key])
            have = _flat_size(available[key])
            if want != have:
                wrong.append(f"{key} has {have} values in the env, {want} in the checkpoint")
    if wrong:
        raise CheckpointError(where, f"obs shape mismatch: {'; '.join(wrong)}")


def _flat_size(value: Any) -> int:
    """The number of values of a shape (a sequence of dims, or a flat size) or an array."""
    if isinstance(value, int | np.integer):
        return int(value)
    shape = getattr(value, "shape", None)  # numpy arrays and torch tensors
    return math.prod(int(d) for d in (value if shape is None else shape))
