"""The scripted expert as an agent: it reads the simulator state, so it is bound to an env.

`load_agent("expert")` returns an `ExpertAgent`; `bind_policy(agent, env)` (or
`agent.bind(env)`) gives an `ExpertPolicy` acting in that env, or `agent.bind([env0, env1])`
one acting in a batch of envs, row `i` in `envs[i]`. Start each episode after `env.reset()`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.errors import ActionError, DexdashError
from dexdash.policy.agents.ref import EXPERT
from dexdash.policy.base import CheckpointInfo, Observation, check_batch, check_row, check_seeds


def _unbound() -> DexdashError:
    return DexdashError(
        "the expert reads the simulator state; bind it to the env it acts in first: "
        "policy = dexdash.policy.bind_policy(policy, env)"
    )


class ExpertPolicy:
    """One scripted expert (`dexdash.sim.tasks.make_expert`) per batch row."""

    def __init__(self, experts: Sequence[Any]) -> None:
        if not experts:
            raise ValueError("ExpertPolicy needs at least one expert")
        self.experts = list(experts)
        self._n = len(self.experts)

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        """Start the first `n` rows' experts (call after resetting their envs); `n` is at
        most the number of bound envs."""
        check_seeds(n, seeds)
        if n > len(self.experts):
            raise ValueError(
                f"start_episode(n={n}) on an expert bound to {len(self.experts)} env(s); "
                f"n must be at most the number of bound envs"
            )
        self._n = n
        for expert in self.experts[:n]:
            expert.start_episode()

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        """Start row `row`'s expert again (call after resetting its env)."""
        self.experts[check_row("ExpertPolicy", self._n, row)].start_episode()

    def __call__(self, obs: Observation) -> np.ndarray:
        return self.act_batch([obs])[0]

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        check_batch("ExpertPolicy", self._n, obs_list)
        actions = np.stack(
            [
                np.asarray(e(obs), dtype=np.float64)
                for e, obs in zip(self.experts[: self._n], obs_list, strict=True)
            ]
        )
        if actions.shape[1:] != (ACTION_DIM,):
            raise ActionError(f"the expert returned actions of shape {actions.shape[1:]}")
        return actions


class ExpertAgent:
    """The unbound expert: `bind(env)` makes the policy; acting before that raises."""

    def bind(self, env: Any) -> ExpertPolicy:
        from dexdash.sim.tasks import make_expert

        envs = list(env) if isinstance(env, list | tuple) else [env]
        return ExpertPolicy([make_expert(e) for e in envs])

    def info(self) -> CheckpointInfo:
        return CheckpointInfo(
            source=EXPERT,
            path=None,
            algo_name=EXPERT,
            env_metadata=None,
            obs_keys=(),
            horizon=None,
            shape_metadata={"ac_dim": ACTION_DIM},
            batched=False,
        )

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        raise _unbound()

    def __call__(self, obs: Observation) -> np.ndarray:
        raise _unbound()

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        raise _unbound()
