"""robomimic's learning-rate schedules (`algo.optim_params.policy.learning_rate`), for
`dexdash train`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

__all__ = ["LR_SCHEDULERS", "LRSchedule", "lr_schedule"]

LR_SCHEDULERS = ("multistep", "linear", "cosine")


@dataclass(frozen=True)
class LRSchedule:
    """robomimic's learning-rate schedule of `algo.optim_params.policy.learning_rate`:
    stepped after every batch (`step_every_batch`) or after every epoch."""

    scheduler: Any | None
    per_batch: bool

    def after_batch(self) -> None:
        if self.scheduler is not None and self.per_batch:
            self.scheduler.step()

    def after_epoch(self) -> None:
        if self.scheduler is not None and not self.per_batch:
            self.scheduler.step()


def lr_schedule(
    optimizer: torch.optim.Optimizer, config: dict[str, Any], *, total_steps: int
) -> LRSchedule:
    """The `LRSchedule` robomimic builds from the config: `multistep` (decay by
    `decay_factor` at each `epoch_schedule` milestone; none: a constant rate), `linear` (to
    `decay_factor` over `epoch_schedule[0]`), `cosine` (after `warmup_steps`, a half cosine
    to 0 over `total_steps` batches). The milestones count batches under `step_every_batch`,
    as in robomimic. ValueError for other settings."""
    rate = config["algo"]["optim_params"]["policy"]["learning_rate"]
    kind = rate.get("scheduler_type", "multistep")
    milestones = [int(e) for e in rate.get("epoch_schedule") or []]
    decay = float(rate.get("decay_factor", 0.1))
    per_batch = bool(rate.get("step_every_batch", False))
    where = "algo.optim_params.policy.learning_rate"
    if kind == "multistep":
        if not milestones:
            return LRSchedule(None, per_batch)
        scheduler: Any = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones, decay)
        return LRSchedule(scheduler, per_batch)
    if kind == "linear":
        if not milestones:
            return LRSchedule(None, per_batch)
        if len(milestones) != 1:
            raise ValueError(
                f"{where}.epoch_schedule of a linear schedule has one end; got {milestones}"
            )
        scheduler = torch.optim.lr_scheduler.LinearLR(
            optimizer, start_factor=1.0, end_factor=decay, total_iters=milestones[0]
        )
        return LRSchedule(scheduler, per_batch)
    if kind == "cosine":
        if not per_batch:
            raise ValueError(f"{where}.scheduler_type cosine needs step_every_batch: true")
        from diffusers.optimization import get_cosine_schedule_with_warmup

        scheduler = get_cosine_schedule_with_warmup(
            optimizer,
            num_warmup_steps=int(rate.get("warmup_steps", 0)),
            num_training_steps=total_steps,
            num_cycles=float(rate.get("num_cycles", 0.5)),
        )
        return LRSchedule(scheduler, True)
    raise ValueError(f"{where}.scheduler_type {kind!r}; allowed: {', '.join(LR_SCHEDULERS)}")
