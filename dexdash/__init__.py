"""dexdash: evaluation of learned bimanual dexterous policies (robomimic's rollout, scaled out).

`dexdash.evaluate(agent=..., n_rollouts=..., ...) -> EvalResult` runs an evaluation as
`dexdash eval` does; `dexdash.run_episode` is one episode, for custom loops;
`policy_from_checkpoint` / `env_from_checkpoint` are robomimic's FileUtils helpers. Names are
imported on first use, so `import dexdash` stays light (no torch, no MuJoCo).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

from dexdash._lazy import lazy_exports

try:
    __version__ = version("dexdash")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "unknown"

_EXPORTS = {
    "evaluate": "dexdash.rollout.evaluate",
    "EvalResult": "dexdash.rollout.eval_result",
    "EvalSpec": "dexdash.spec",
    "run_episode": "dexdash.rollout.runner",
    "policy_from_checkpoint": "dexdash.policy.agents.loader",
    "env_from_checkpoint": "dexdash.policy.agents.loader",
}

__all__ = [
    "EvalResult",
    "EvalSpec",
    "env_from_checkpoint",
    "evaluate",
    "policy_from_checkpoint",
    "run_episode",
]

if TYPE_CHECKING:
    from dexdash.policy.agents.loader import env_from_checkpoint, policy_from_checkpoint
    from dexdash.rollout.eval_result import EvalResult
    from dexdash.rollout.evaluate import evaluate
    from dexdash.rollout.runner import run_episode
    from dexdash.spec import EvalSpec

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
