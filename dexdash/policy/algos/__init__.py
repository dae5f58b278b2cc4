"""The algorithms dexdash runs and trains, one folder each, chosen by name from `ALGOS`.

An algorithm is a folder `algos/<name>/`: `config.py` reads and checks its robomimic
config without torch (what a server checks before it queues a job), `policy.py` builds its
network and acts (torch), `train.py` is its gradient step. `ALGOS` maps a checkpoint's
`algo_name` to its `Algo`; nothing else in the package names an algorithm. Adding one is a
folder and an entry here.

The runtime pieces are named by import path and imported on first use, so reading the
registry (and checking a checkpoint) stays torch-free.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

from dexdash.errors import CheckpointError, UnknownNameError
from dexdash.policy.algos.bc import config as bc_config
from dexdash.policy.algos.diffusion_policy import config as dp_config
from dexdash.policy.checkpoint import config as cfg

if TYPE_CHECKING:
    import torch

    from dexdash.policy.base import Policy
    from dexdash.policy.checkpoint.file import Checkpoint
    from dexdash.policy.checkpoint.obs_spec import ObsSpec
    from dexdash.policy.train.trainer import Trainer

__all__ = [
    "ALGOS",
    "BC",
    "DIFFUSION_POLICY",
    "SUPPORTED_ALGOS",
    "Algo",
    "algo",
    "default_config",
    "eval_steps_takers",
]


def _attribute(path: str) -> Any:
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class Algo:
    """An algorithm: how its config is read and checked, which policy class acts for its
    checkpoints and which trainer trains it, and the few ways its files differ.

    `policy` and `trainer` are `"module:name"` paths, imported when first used (torch).
    """

    name: str
    algo_config: Callable[[], dict[str, Any]]  # robomimic's default `algo` block
    # The checkpoint's config and weights checked against each other, torch-free;
    # (checkpoint, obs_dim, dp_eval_steps) -> None, CheckpointError naming the fault.
    check: Callable[[Checkpoint, int, int | None], None]
    policy: str  # a class with `from_checkpoint(ckpt, *, device, [dp_eval_steps])`
    trainer: str  # (config, obs spec, device, total_steps=) -> Trainer
    # (config, the user's overrides) -> the config training uses (defaults it derives).
    train_config: Callable[[dict[str, Any], Mapping[str, Any] | None], dict[str, Any]]
    # config -> (observation frames, action steps) of one training sample, recorded in it.
    sample_horizons: Callable[[dict[str, Any]], tuple[int, int]]
    # (config, dp_eval_steps) -> None, ValueError when the config cannot denoise in that
    # many inference steps; None: the algorithm has no steps to set (`dp_eval_steps`).
    check_steps: Callable[[Mapping[str, Any], int], None] | None = None
    group_norm: bool = False  # its image encoders use GroupNorm, not BatchNorm
    ema: bool = False  # robomimic 0.5 stores its EMA weights (`model["ema"]`)
    dexcap: bool = False  # DexCap's robomimic fork writes this algorithm too
    robomimic_since: str = "0.3"  # the first robomimic version that has it

    @property
    def eval_steps(self) -> bool:
        """Whether it takes `dp_eval_steps` (inference denoising steps)."""
        return self.check_steps is not None

    def check_eval_steps(self, source: object, dp_eval_steps: int | None) -> None:
        """CheckpointError when `dp_eval_steps` is given to an algorithm without them."""
        if dp_eval_steps is not None and not self.eval_steps:
            raise no_eval_steps(source, self.name)

    def check_checkpoint(
        self, ckpt: Checkpoint, *, obs_dim: int, dp_eval_steps: int | None = None
    ) -> None:
        """Raise CheckpointError unless dexdash can build `ckpt`'s policy (with
        `dp_eval_steps`), judged from its config and metadata alone."""
        self.check_eval_steps(str(ckpt.path), dp_eval_steps)
        self.check(ckpt, obs_dim, dp_eval_steps)

    def build_policy(
        self,
        ckpt: Checkpoint,
        *,
        device: str | torch.device | None = None,
        dp_eval_steps: int | None = None,
    ) -> Policy:
        """The rollout policy of a loaded checkpoint of this algorithm."""
        self.check_eval_steps(str(ckpt.path), dp_eval_steps)
        policy_class = _attribute(self.policy)
        if self.eval_steps:
            return policy_class.from_checkpoint(ckpt, device=device, dp_eval_steps=dp_eval_steps)
        return policy_class.from_checkpoint(ckpt, device=device)

    def make_trainer(
        self, config: dict[str, Any], spec: ObsSpec, device: torch.device, *, total_steps: int
    ) -> Trainer:
        """The trainer of this algorithm on the observations of `spec`."""
        return _attribute(self.trainer)(config, spec, device, total_steps=total_steps)


def _folder(config: ModuleType, policy_class: str, trainer: str, **traits: Any) -> Algo:
    """The `Algo` of the folder `algos/<config.NAME>/`: its `config.py` (the module given:
    `algo_config`, `check_checkpoint`, `train_config`, `sample_horizons`), the class
    `policy_class` in its `policy.py` and the function `trainer` in its `train.py`."""
    home = f"dexdash.policy.algos.{config.NAME}"
    return Algo(
        name=config.NAME,
        algo_config=config.algo_config,
        check=config.check_checkpoint,
        policy=f"{home}.policy:{policy_class}",
        trainer=f"{home}.train:{trainer}",
        train_config=config.train_config,
        sample_horizons=config.sample_horizons,
        **traits,
    )


BC = bc_config.NAME
DIFFUSION_POLICY = dp_config.NAME

ALGOS: dict[str, Algo] = {
    BC: _folder(bc_config, "BCPolicy", "bc_trainer"),
    DIFFUSION_POLICY: _folder(
        dp_config,
        "DiffusionPolicy",
        "diffusion_trainer",
        check_steps=dp_config.check_eval_steps,
        group_norm=True,
        ema=True,
        dexcap=True,
        robomimic_since="0.5",
    ),
}
SUPPORTED_ALGOS = tuple(ALGOS)  # every one is evaluated and trained


def algo(name: str) -> Algo:
    """The `Algo` called `name`; UnknownNameError listing the known ones."""
    if name not in ALGOS:
        raise UnknownNameError("algorithm", name, SUPPORTED_ALGOS)
    return ALGOS[name]


def eval_steps_takers() -> str:
    """The algorithms that take `dp_eval_steps`, for an error message ("a or b")."""
    return " or ".join(a.name for a in ALGOS.values() if a.eval_steps)


def no_eval_steps(source: object, algo_name: str) -> CheckpointError:
    """The error for `dp_eval_steps` given to an agent that has no denoising steps."""
    return CheckpointError(
        source,
        f"dp_eval_steps only applies to {eval_steps_takers()} agents; this agent is {algo_name}",
    )


def default_config(algo_name: str) -> dict[str, Any]:
    """The full default config of a trainable algorithm (`bc` or `diffusion_policy`)."""
    spec = algo(algo_name)
    config = cfg.common_config(algo_name)
    config["algo"] = spec.algo_config()
    return spec.train_config(config, None)
