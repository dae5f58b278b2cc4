"""The settings of a robomimic `bc` config that dexdash runs, checked (torch-free).

robomimic's `bc` algo has variants chosen by its config: a deterministic MLP head (the
default), a Gaussian head (`algo.gaussian.enabled`), a GMM head (`algo.gmm.enabled`), and an
RNN before either (`algo.rnn.enabled`: BC-RNN). dexdash runs all of these as robomimic's
`RolloutPolicy` does at evaluation: the Gaussian and GMM heads in their low-noise mode
(`low_noise_eval`, robomimic's default), BC-RNN with its hidden state reset every
`algo.rnn.horizon` steps. What robomimic can do and dexdash cannot (a VAE or transformer
policy, an open-loop RNN, a stochastic head outside low-noise evaluation, frame stacking
without an RNN) is refused with what is supported, never run approximately.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from dexdash.errors import CheckpointError
from dexdash.policy.checkpoint import config as cfg

if TYPE_CHECKING:
    from dexdash.policy.checkpoint.file import Checkpoint

__all__ = [
    "HEADS",
    "NAME",
    "RNN_TYPES",
    "BCSettings",
    "RNNSettings",
    "algo_config",
    "bc_settings",
    "check_checkpoint",
    "layer_dims",
    "sample_horizons",
    "train_config",
]

NAME = "bc"

HEADS = ("deterministic", "gaussian", "gmm")
RNN_TYPES = ("LSTM", "GRU")
_SUPPORTED = (
    "bc (MLP), bc with a Gaussian or GMM head (low_noise_eval), and BC-RNN (LSTM or GRU) with "
    "either head"
)


@dataclass(frozen=True)
class RNNSettings:
    """BC-RNN: the RNN's type and size, and the steps after which its state is reset."""

    rnn_type: str
    horizon: int
    hidden_dim: int
    num_layers: int
    bidirectional: bool


@dataclass(frozen=True)
class BCSettings:
    """What a bc checkpoint's policy is: its head (and GMM modes) and its RNN, if any."""

    head: str
    num_modes: int | None = None
    rnn: RNNSettings | None = None


def _enabled(config: Mapping[str, Any], block: str) -> bool:
    return bool(cfg.get(config, f"algo.{block}.enabled", False))


def _low_noise(config: Mapping[str, Any], head: str) -> None:
    if not cfg.get(config, f"algo.{head}.low_noise_eval", True):
        raise ValueError(
            f"algo.{head}.low_noise_eval is false: robomimic then samples the full {head} "
            f"distribution at evaluation, which dexdash does not run; supported: {_SUPPORTED}"
        )


def bc_settings(config: Mapping[str, Any]) -> BCSettings:
    """The `BCSettings` of a bc config; ValueError naming what dexdash does not run."""
    for block in ("vae", "transformer"):
        if _enabled(config, block):
            raise ValueError(
                f"algo.{block}.enabled: robomimic's bc with a {block.upper()} policy is not "
                f"supported by dexdash; supported: {_SUPPORTED}"
            )
    if _enabled(config, "gaussian") and _enabled(config, "gmm"):
        raise ValueError("algo.gaussian.enabled and algo.gmm.enabled are both true; pick one")
    head = "deterministic"
    num_modes = None
    if _enabled(config, "gaussian"):
        head = "gaussian"
        _low_noise(config, head)
    elif _enabled(config, "gmm"):
        head = "gmm"
        _low_noise(config, head)
        num_modes = int(cfg.get(config, "algo.gmm.num_modes", 5))
    rnn = None
    if _enabled(config, "rnn"):
        rnn_type = str(cfg.get(config, "algo.rnn.rnn_type", "LSTM"))
        if rnn_type not in RNN_TYPES:
            raise ValueError(
                f"algo.rnn.rnn_type {rnn_type!r} is not supported; supported: "
                f"{', '.join(RNN_TYPES)}"
            )
        if cfg.get(config, "algo.rnn.open_loop", False):
            raise ValueError(
                f"algo.rnn.open_loop is true, which dexdash does not run; supported: {_SUPPORTED}"
            )
        rnn = RNNSettings(
            rnn_type=rnn_type,
            horizon=int(cfg.get(config, "algo.rnn.horizon", 10)),
            hidden_dim=int(cfg.get(config, "algo.rnn.hidden_dim", 400)),
            num_layers=int(cfg.get(config, "algo.rnn.num_layers", 2)),
            bidirectional=bool(cfg.get(config, "algo.rnn.kwargs.bidirectional", False)),
        )
        if rnn.horizon < 1:
            raise ValueError(f"algo.rnn.horizon must be >= 1; got {rnn.horizon}")
    elif int(cfg.get(config, "train.frame_stack", 1)) > 1:
        raise ValueError(
            "train.frame_stack > 1 for a bc policy without an RNN: robomimic feeds such a "
            f"policy stacked frames, which dexdash does not run; supported: {_SUPPORTED}"
        )
    return BCSettings(head=head, num_modes=num_modes, rnn=rnn)


def check_checkpoint(ckpt: Checkpoint, obs_dim: int, dp_eval_steps: int | None) -> None:
    """CheckpointError unless dexdash runs this bc checkpoint's config (`bc_settings`)."""
    try:
        bc_settings(ckpt.config)
    except ValueError as exc:
        raise CheckpointError(ckpt.path, str(exc)) from None


def algo_config() -> dict[str, Any]:
    """robomimic's default `algo` block of bc, with dexdash's defaults."""
    low_noise = {"std_activation": "softplus", "low_noise_eval": True}
    return {
        "optim_params": cfg.optim_params(
            "adam", {"epoch_schedule": [], "scheduler_type": "multistep"}, l2=0.0
        ),
        "loss": {"l2_weight": 1.0, "l1_weight": 0.0, "cos_weight": 0.0},
        "actor_layer_dims": [1024, 1024],
        "gaussian": {
            "enabled": False,
            "fixed_std": False,
            "init_std": 0.1,
            "min_std": 0.01,
            **low_noise,
        },
        "gmm": {"enabled": False, "num_modes": 5, "min_std": 0.0001, **low_noise},
        "vae": {"enabled": False},
        "rnn": {
            "enabled": False,
            "horizon": 10,
            "hidden_dim": 400,
            "rnn_type": "LSTM",
            "num_layers": 2,
            "open_loop": False,
            "kwargs": {"bidirectional": False},
        },
        "transformer": {"enabled": False},
    }


def layer_dims(config: Mapping[str, Any], *, allow_empty: bool = False) -> list[int]:
    """`algo.actor_layer_dims` of a bc config (robomimic's default when missing); ValueError
    when empty, unless `allow_empty` (BC-RNN: the RNN's output feeds the head directly)."""
    default = algo_config()["actor_layer_dims"]
    dims = [int(d) for d in cfg.get(config, "algo.actor_layer_dims", default)]
    if not dims and not allow_empty:
        raise ValueError("algo.actor_layer_dims is empty; give at least one hidden width")
    return dims


def train_config(config: dict[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """The config bc trains with: as given (it derives nothing)."""
    return config


def sample_horizons(config: dict[str, Any]) -> tuple[int, int]:
    """One observation frame and one action per training sample (more frames need an RNN,
    which dexdash does not train); the config is left as it is."""
    return 1, 1
