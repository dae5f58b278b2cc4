"""What an algorithm's training gives the loop: one gradient step, the weights to save and
what the checkpoint records of its network (`Trainer`), and the pieces every algorithm's
step shares."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from dexdash.policy.train.lr_schedule import LRSchedule

__all__ = ["Trainer", "cpu_state", "descend", "optimizer_settings"]


@dataclass(frozen=True)
class Trainer:
    """One gradient step (obs, vision, actions) -> loss; the weights to save (nets, EMA or
    None); what the checkpoint records of the network under DEXDASH_KEY; the lr schedule
    (the loop steps it after each epoch)."""

    step: Callable[[torch.Tensor, dict[str, torch.Tensor], torch.Tensor], float]
    serialize: Callable[[], tuple[dict[str, torch.Tensor], dict[str, torch.Tensor] | None]]
    metadata: dict[str, Any]
    schedule: LRSchedule


def optimizer_settings(config: dict[str, Any]) -> tuple[float, float]:
    """The config's initial learning rate and L2 weight decay."""
    optim = config["algo"]["optim_params"]["policy"]
    lr = float(optim["learning_rate"]["initial"])
    return lr, float(optim.get("regularization", {}).get("L2", 0.0))


def descend(optimizer: torch.optim.Optimizer, schedule: LRSchedule, loss: torch.Tensor) -> float:
    """One optimizer step on `loss` (and the schedule's per-batch step); the loss's value."""
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    schedule.after_batch()
    return float(loss.detach())


def cpu_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """A CPU copy of the state dict; a tensor registered under two names (robomimic's
    VisualCore names its backbone twice) stays one tensor, so it is saved once."""
    copies: dict[tuple[int, torch.Size], torch.Tensor] = {}
    state = {}
    for name, value in module.state_dict().items():
        key = (value.data_ptr(), value.shape)
        if key not in copies:
            copies[key] = value.detach().cpu().clone()
        state[name] = copies[key]
    return state
