"""DDPM and DDIM sampling steps for inference: diffusers' arithmetic, without importing it.

Importing `diffusers` costs about 2.5 s of CPU on top of torch (it pulls in `torch._dynamo`
and its whole utility layer), in every process that loads a diffusion policy: each
`dexdash eval` run and each spawned worker. Inference needs only the noise schedule and
one update rule per scheduler, so this module reproduces `DDPMScheduler.step` (variance
type `fixed_small`) and `DDIMScheduler.step` (eta 0) operation for operation, for the
settings robomimic's diffusion policy uses (clipping of the predicted sample, `epsilon` or
`sample` prediction). Training still uses diffusers (`add_noise`, EMA).

DDPM has two rules (`rule=`), because diffusers changed its DDPM step after the version
robomimic pins (0.11.1), and robomimic's policies act by that version:

- "robomimic" (the default, what policies use): diffusers 0.11.1. The inference timesteps are
  `arange(0, T, T // n)` from the last (which is more than `n` when `n` does not divide T),
  and every step goes back to `t - 1` in its posterior, whichever timestep comes next; the
  step's beta is the schedule's `betas[t]`. With `n = T` (robomimic's default) this is the
  textbook DDPM.
- "diffusers": today's diffusers (`leading` spacing, `n` steps, the posterior to the next
  timestep, beta from the cumulative alphas). The tests compare it with the installed
  diffusers bit for bit. With `n = T` the two rules differ only by float32 rounding.

DDIM is the same in both versions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

__all__ = [
    "BETA_SCHEDULES",
    "DDPM_RULES",
    "PREDICTION_TYPES",
    "DDIMSampler",
    "DDPMSampler",
    "betas",
]

BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")
PREDICTION_TYPES = ("epsilon", "sample")
_BETA_START = 0.0001  # diffusers' defaults, which robomimic's configs leave as they are
_BETA_END = 0.02
_MAX_BETA = 0.999


def betas(
    schedule: str,
    num_train_timesteps: int,
    *,
    beta_start: float = _BETA_START,
    beta_end: float = _BETA_END,
) -> torch.Tensor:
    """The noise schedule's betas (float32), as diffusers computes them (`beta_start` and
    `beta_end` bound the linear schedules; the cosine one has no bounds)."""
    if schedule == "linear":
        return torch.linspace(beta_start, beta_end, num_train_timesteps, dtype=torch.float32)
    if schedule == "scaled_linear":
        return (
            torch.linspace(beta_start**0.5, beta_end**0.5, num_train_timesteps, dtype=torch.float32)
            ** 2
        )
    if schedule == "squaredcos_cap_v2":  # the Glide cosine schedule

        def alpha_bar(t: float) -> float:
            return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

        values = []
        for i in range(num_train_timesteps):
            t1, t2 = i / num_train_timesteps, (i + 1) / num_train_timesteps
            values.append(min(1 - alpha_bar(t2) / alpha_bar(t1), _MAX_BETA))
        return torch.tensor(values, dtype=torch.float32)
    raise ValueError(f"beta_schedule {schedule!r} is not one of {', '.join(BETA_SCHEDULES)}")


# What draws a step's noise: one generator, one per row, or torch's global one.
Generators = torch.Generator | list[torch.Generator] | None


def _noise(shape: Sequence[int], generator: Generators, like: torch.Tensor) -> torch.Tensor:
    """Gaussian noise drawn as diffusers' `randn_tensor` draws it (one generator per row)."""
    if isinstance(generator, list) and len(generator) == 1:
        generator = generator[0]
    if isinstance(generator, list):
        rows = [torch.randn((1, *shape[1:]), generator=g, dtype=like.dtype) for g in generator]
        return torch.cat(rows, dim=0).to(like.device)
    return torch.randn(tuple(shape), generator=generator, dtype=like.dtype).to(like.device)


class _Sampler:
    """What both samplers share: the schedule, `timesteps` after `set_timesteps(n)`."""

    def __init__(
        self,
        *,
        num_train_timesteps: int,
        beta_schedule: str,
        clip_sample: bool,
        prediction_type: str,
        steps_offset: int = 0,
        clip_sample_range: float = 1.0,
        beta_start: float = _BETA_START,
        beta_end: float = _BETA_END,
    ) -> None:
        if prediction_type not in PREDICTION_TYPES:
            raise ValueError(
                f"prediction_type {prediction_type!r} is not one of {', '.join(PREDICTION_TYPES)}"
            )
        self.num_train_timesteps = int(num_train_timesteps)
        self.clip_sample = bool(clip_sample)
        self.clip_sample_range = float(clip_sample_range)
        self.prediction_type = prediction_type
        self.steps_offset = int(steps_offset)
        self.betas = betas(
            beta_schedule, self.num_train_timesteps, beta_start=beta_start, beta_end=beta_end
        )
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(self.alphas, dim=0)
        # The cumulative alpha before the first step (DDIM may take the schedule's first).
        self.final_alpha_cumprod = torch.tensor(1.0)
        self.num_inference_steps: int | None = None
        self.timesteps = torch.from_numpy(np.arange(0, self.num_train_timesteps)[::-1].copy())

    def set_timesteps(self, num_inference_steps: int) -> None:
        """`leading` spacing: every (T // n)-th training step, from the last."""
        n = int(num_inference_steps)
        if not 1 <= n <= self.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps must be 1..{self.num_train_timesteps} (the training "
                f"timesteps); got {num_inference_steps}"
            )
        self.num_inference_steps = n
        step_ratio = self.num_train_timesteps // n
        timesteps = (np.arange(0, n) * step_ratio).round()[::-1].copy().astype(np.int64)
        timesteps += self.steps_offset
        self.timesteps = torch.from_numpy(timesteps)

    def _previous(self, timestep: int) -> int:
        assert self.num_inference_steps is not None, "call set_timesteps first"
        return timestep - self.num_train_timesteps // self.num_inference_steps

    def _alphas(self, t: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The cumulative alphas at step `t` and at the step before it."""
        prev_t = self._previous(t)
        alpha_prod_t_prev = self.alphas_cumprod[prev_t] if prev_t >= 0 else self.final_alpha_cumprod
        return self.alphas_cumprod[t], alpha_prod_t_prev

    def _x0(
        self, model_output: torch.Tensor, sample: torch.Tensor, alpha_prod_t: torch.Tensor
    ) -> torch.Tensor:
        """The clean sample the model predicts (before clipping)."""
        if self.prediction_type == "epsilon":
            return (sample - (1 - alpha_prod_t) ** (0.5) * model_output) / alpha_prod_t ** (0.5)
        return model_output

    def _clip(self, x0: torch.Tensor) -> torch.Tensor:
        if self.clip_sample:
            return x0.clamp(-self.clip_sample_range, self.clip_sample_range)
        return x0

    def step(
        self,
        model_output: torch.Tensor,
        timestep: int | torch.Tensor,
        sample: torch.Tensor,
        generator: Generators = None,
    ) -> torch.Tensor:
        """The sample one denoising step earlier (`prev_sample` of diffusers' output);
        `generator` draws the noise the step adds, if it adds any."""
        return self._step(model_output, int(timestep), sample, generator)

    def _step(
        self, model_output: torch.Tensor, t: int, sample: torch.Tensor, generator: Generators
    ) -> torch.Tensor:
        raise NotImplementedError


DDPM_RULES = ("robomimic", "diffusers")


class DDPMSampler(_Sampler):
    """`diffusers.DDPMScheduler` at inference (variance type `fixed_small`), by `rule` (see
    the module docstring)."""

    def __init__(self, *, rule: str = "robomimic", **kwargs: object) -> None:
        if rule not in DDPM_RULES:
            raise ValueError(f"DDPM rule {rule!r} is not one of {', '.join(DDPM_RULES)}")
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self.rule = rule

    def set_timesteps(self, num_inference_steps: int) -> None:
        super().set_timesteps(num_inference_steps)
        if self.rule == "robomimic":
            n = int(num_inference_steps)
            spaced = np.arange(0, self.num_train_timesteps, self.num_train_timesteps // n)
            self.timesteps = torch.from_numpy(spaced[::-1].copy().astype(np.int64))

    def _previous(self, timestep: int) -> int:
        return timestep - 1 if self.rule == "robomimic" else super()._previous(timestep)

    def _beta_alpha(self, t: int, alpha_prod_t_prev: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The step's beta and alpha: the schedule's (robomimic) or from the cumulative
        alphas (diffusers)."""
        if self.rule == "robomimic":
            return self.betas[t], self.alphas[t]
        current_alpha_t = self.alphas_cumprod[t] / alpha_prod_t_prev
        return 1 - current_alpha_t, current_alpha_t

    def _step(
        self, model_output: torch.Tensor, t: int, sample: torch.Tensor, generator: Generators
    ) -> torch.Tensor:
        alpha_prod_t, alpha_prod_t_prev = self._alphas(t)
        beta_prod_t = 1 - alpha_prod_t
        beta_prod_t_prev = 1 - alpha_prod_t_prev
        current_beta_t, current_alpha_t = self._beta_alpha(t, alpha_prod_t_prev)
        x0 = self._clip(self._x0(model_output, sample, alpha_prod_t))
        x0_coeff = (alpha_prod_t_prev ** (0.5) * current_beta_t) / beta_prod_t
        sample_coeff = current_alpha_t ** (0.5) * beta_prod_t_prev / beta_prod_t
        prev_sample = x0_coeff * x0 + sample_coeff * sample
        if t > 0:
            noise = _noise(model_output.shape, generator, model_output)
            prev_sample = prev_sample + (self._variance(t) ** 0.5) * noise
        return prev_sample

    def _variance(self, t: int) -> torch.Tensor:
        alpha_prod_t, alpha_prod_t_prev = self._alphas(t)
        current_beta_t, _ = self._beta_alpha(t, alpha_prod_t_prev)
        variance = (1 - alpha_prod_t_prev) / (1 - alpha_prod_t) * current_beta_t
        return torch.clamp(variance, min=1e-20)


class DDIMSampler(_Sampler):
    """`diffusers.DDIMScheduler` at inference (eta 0: deterministic)."""

    def __init__(self, *, set_alpha_to_one: bool = True, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self.final_alpha_cumprod = torch.tensor(1.0) if set_alpha_to_one else self.alphas_cumprod[0]

    def _step(
        self, model_output: torch.Tensor, t: int, sample: torch.Tensor, generator: Generators
    ) -> torch.Tensor:
        # `generator` is unused: eta 0 adds no noise.
        alpha_prod_t, alpha_prod_t_prev = self._alphas(t)
        x0 = self._x0(model_output, sample, alpha_prod_t)
        if self.prediction_type == "epsilon":
            epsilon = model_output
        else:
            epsilon = (sample - alpha_prod_t ** (0.5) * x0) / (1 - alpha_prod_t) ** (0.5)
        x0 = self._clip(x0)
        # diffusers computes the eta-scaled deviation even at eta 0; it is 0.0 here.
        std_dev_t = 0.0
        direction = (1 - alpha_prod_t_prev - std_dev_t**2) ** (0.5) * epsilon
        return alpha_prod_t_prev ** (0.5) * x0 + direction
