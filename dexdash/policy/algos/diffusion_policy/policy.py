"""robomimic's Diffusion Policy (UNet): networks, noise schedulers and the rollout policy.

Low-dim observations condition the UNet as they are; images and point clouds go through the
obs encoder first (`dexdash.policy.nn.obs_encoder`: robomimic's `VisualCore` with GroupNorm,
DexCap's `PointNet`), one frame at a time.

Inference follows robomimic: the last `To` observations (the first one repeated at episode
start) condition the denoising of a `Tp`-step action chunk; actions `[To-1 : To-1+Ta]` of it,
exactly `Ta` of them, are queued and executed before the next inference.
"""

from __future__ import annotations

import threading
import warnings
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from dexdash.policy.algos.diffusion_policy.config import (
    DiffusionSettings,
    UnetSizes,
    checked_network,
    diffusion_settings,
)
from dexdash.policy.algos.diffusion_policy.sampler import DDIMSampler, DDPMSampler
from dexdash.policy.algos.step_inputs import (
    StepInputs,
    cloud_generators,
    seeded_generators,
    stack_inputs,
    step_inputs,
)
from dexdash.policy.base import Observation, check_batch, check_row, check_rows, check_seeds
from dexdash.policy.checkpoint.file import Checkpoint
from dexdash.policy.checkpoint.obs_spec import ObsSpec, obs_spec
from dexdash.policy.checkpoint.weights import load_weights
from dexdash.policy.device import resolve_device
from dexdash.policy.nn.obs_encoder import vision_encoder
from dexdash.policy.nn.unet import ConditionalUnet1D

__all__ = [
    "ConditionalUnet1D",
    "DiffusionPolicy",
    "DiffusionSettings",
    "LowDimObsEncoder",
    "build_nets",
    "diffusion_settings",
    "make_noise_scheduler",
    "make_sampler",
]


def _scheduler_kwargs(settings: DiffusionSettings) -> dict[str, Any]:
    return {
        "num_train_timesteps": settings.num_train_timesteps,
        "beta_schedule": settings.beta_schedule,
        "clip_sample": settings.clip_sample,
        "prediction_type": settings.prediction_type,
    }


def _with_timesteps(settings: DiffusionSettings, ddpm: Any, ddim: Any) -> Any:
    """`ddpm` or `ddim` (a scheduler class) built from `settings`, its inference timesteps
    already set."""
    common = _scheduler_kwargs(settings)
    if settings.scheduler == "ddpm":
        built = ddpm(**common)
    else:
        built = ddim(
            **common,
            set_alpha_to_one=settings.set_alpha_to_one,
            steps_offset=settings.steps_offset,
        )
    built.set_timesteps(settings.num_inference_timesteps)
    return built


def make_noise_scheduler(settings: DiffusionSettings) -> Any:
    """The diffusers scheduler of `settings` (training adds noise with it), its inference
    timesteps already set. (diffusers' schedulers are typed as Any: their methods are not
    declared on the classes.)"""
    from diffusers import DDIMScheduler, DDPMScheduler

    return _with_timesteps(settings, DDPMScheduler, DDIMScheduler)


def make_sampler(settings: DiffusionSettings) -> DDPMSampler | DDIMSampler:
    """The inference-time sampler of `settings` (`sampler`: diffusers' steps without its
    import), its inference timesteps already set."""
    sampler: DDPMSampler | DDIMSampler = _with_timesteps(settings, DDPMSampler, DDIMSampler)
    return sampler


class LowDimObsEncoder(nn.Module):
    """robomimic's low-dim obs encoder: the normalised features as they are (no parameters)."""

    def __init__(self, obs_dim: int) -> None:
        super().__init__()
        self.obs_dim = obs_dim

    def forward(
        self, obs: torch.Tensor, vision: Mapping[str, torch.Tensor] | None = None
    ) -> torch.Tensor:
        return obs


def build_nets(
    sizes: UnetSizes, *, obs_dim: int, encoder: nn.Module | None = None
) -> nn.ModuleDict:
    """`nets` with robomimic's names: `policy.obs_encoder` (`encoder`, e.g. an
    `ObservationGroupEncoder` for vision keys; by default the low-dim one, which has no
    parameters), `policy.noise_pred_net`."""
    unet = ConditionalUnet1D(**asdict(sizes))  # its fields are the UNet's keywords
    obs_encoder = LowDimObsEncoder(obs_dim) if encoder is None else encoder
    policy = nn.ModuleDict({"obs_encoder": obs_encoder, "noise_pred_net": unet})
    return nn.ModuleDict({"policy": policy}).float()


class DiffusionPolicy:
    """A trained diffusion policy acting on batches of low-dim observation streams.

    Built with `DiffusionPolicy.from_checkpoint`. The EMA weights (`model["ema"]`) are used
    when the checkpoint has them. Without `seeds` in `start_episode` the noise comes from
    torch's global generator (`torch.manual_seed` makes a run repeatable); with seeds each row
    draws from its own generator, so batched rows equal single runs up to float rounding.
    """

    # Calls for disjoint rows may run on two threads at once (`dexdash.rollout.lanes`): a
    # row's history, queue and generators are its own, and the network is only read.
    concurrent_rows = True

    def __init__(
        self,
        nets: nn.ModuleDict,
        settings: DiffusionSettings,
        spec: ObsSpec,
        *,
        device: str | torch.device | None = None,
    ) -> None:
        self.device = resolve_device(device)
        self.nets = nets.to(self.device).eval()
        self.settings = settings
        self.spec = spec
        self.scheduler = make_sampler(settings)
        self.action_dim = spec.action_normalizer.dim
        self.inference_count = 0
        self._traced: tuple[nn.Module, Any] | None = None  # the UNet and its trace
        self.start_episode(1)

    @classmethod
    def from_checkpoint(
        cls,
        ckpt: Checkpoint,
        *,
        device: str | torch.device | None = None,
        dp_eval_steps: int | None = None,
    ) -> DiffusionPolicy:
        """Build the network the weights describe and load them: the EMA weights when the
        config enables EMA, else the trained ones (what robomimic acts with)."""
        spec = obs_spec(ckpt)
        net = checked_network(ckpt, obs_dim=spec.obs_dim, dp_eval_steps=dp_eval_steps)
        with torch.device("meta"):  # the checkpoint's weights replace any initialisation
            nets = build_nets(net.sizes, obs_dim=spec.obs_dim, encoder=vision_encoder(spec))
        load_weights(ckpt, nets, net.weights, net.weights_name, assign=True)
        return cls(nets, net.settings, spec, device=device)

    @property
    def _policy_nets(self) -> nn.ModuleDict:
        return cast(nn.ModuleDict, self.nets["policy"])

    @property
    def noise_pred_net(self) -> ConditionalUnet1D:
        return cast(ConditionalUnet1D, self._policy_nets["noise_pred_net"])

    @property
    def num_inference_steps(self) -> int:
        return len(self.scheduler.timesteps)

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        """Start `n` episodes: empty observation histories and action queues."""
        seeds = check_seeds(n, seeds)
        self._n = n
        self._generators = None if seeds is None else seeded_generators(seeds)
        self._obs_history: list[deque[StepInputs]] = [
            deque(maxlen=self.settings.observation_horizon) for _ in range(n)
        ]
        self._cloud_rngs = cloud_generators(self.spec, seeds, n)
        self._action_queue: list[deque[np.ndarray]] = [deque() for _ in range(n)]

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        """Start a new episode in `row` only (see `dexdash.policy.base.RowRestartPolicy`)."""
        row = check_row("DiffusionPolicy", self._n, row)
        self._obs_history[row] = deque(maxlen=self.settings.observation_horizon)
        self._action_queue[row] = deque()
        if self._generators is not None:
            self._generators[row] = seeded_generators([seed])[0]
        fresh = cloud_generators(self.spec, [seed], 1)
        if self._cloud_rngs is not None and fresh is not None:
            self._cloud_rngs[row] = fresh[0]

    def queued_actions(self, row: int) -> int:
        """Actions row `row` has queued (see `dexdash.policy.base.ChunkedPolicy`)."""
        return len(self._action_queue[check_row("DiffusionPolicy", self._n, row)])

    def take_queued(self, row: int) -> list[np.ndarray]:
        """Row `row`'s queued actions, taken off its queue (see `ChunkedPolicy`)."""
        queue = self._action_queue[check_row("DiffusionPolicy", self._n, row)]
        taken = list(queue)
        queue.clear()
        return taken

    def __call__(self, obs: Observation) -> np.ndarray:
        return self.act_batch([obs])[0]

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        check_batch("DiffusionPolicy", self._n, obs_list)
        return self.act_rows(range(self._n), obs_list)

    def act_rows(self, rows: Sequence[int], obs_list: Sequence[Observation]) -> np.ndarray:
        """The actions of `rows` only (see `dexdash.policy.base.RowSubsetPolicy`): the rows
        whose queue is empty denoise in one forward."""
        rows = check_rows("DiffusionPolicy", self._n, rows, obs_list)
        to = self.settings.observation_horizon
        for row, obs in zip(rows, obs_list, strict=True):
            history = self._obs_history[row]
            inputs = step_inputs(self.spec, obs, self._cloud_rngs, row)
            history.extend([inputs] * (to if not history else 1))
        empty = [i for i in rows if not self._action_queue[i]]
        if empty:
            stacked = stack_inputs([list(self._obs_history[i]) for i in empty])
            generators = None
            if self._generators is not None:
                generators = [self._generators[i] for i in empty]
            chunk = self.sample_chunk(stacked, generators=generators)
            executed = chunk[:, self.settings.execute_start : self.settings.execute_stop]
            for row, actions in zip(empty, executed, strict=True):
                self._action_queue[row].extend(self.spec.action_normalizer.unnormalize(actions))
        return np.stack([self._action_queue[i].popleft() for i in rows])

    @torch.no_grad()
    def sample_chunk(
        self,
        obs_history: np.ndarray | StepInputs,
        *,
        generators: Sequence[torch.Generator] | None = None,
    ) -> np.ndarray:
        """Denoise action chunks (B, Tp, A), normalised, for histories: low-dim features
        (B, To, D), or `StepInputs` stacked to (B, To, ...) for a policy with vision."""
        self.inference_count += 1
        inputs = obs_history if isinstance(obs_history, StepInputs) else StepInputs(obs_history)
        lowdim, vision = inputs.tensors(self.device)
        policy = self._policy_nets
        obs_cond = policy["obs_encoder"](lowdim, vision).flatten(start_dim=1)
        batch = lowdim.shape[0]
        shape = (self.settings.prediction_horizon, self.action_dim)
        if generators is None:
            sample = torch.randn((batch, *shape), device=self.device)
        else:
            sample = torch.cat([torch.randn((1, *shape), generator=g) for g in generators])
            sample = sample.to(self.device)
        step_generator: torch.Generator | list[torch.Generator] | None = None
        if generators is not None:
            step_generator = generators[0] if len(generators) == 1 else list(generators)
        denoise = self._denoiser(sample, self.scheduler.timesteps[0], obs_cond)
        with torch.jit.optimized_execution(False):  # this thread's executor: see `_denoiser`
            for t in self.scheduler.timesteps:
                noise_pred = denoise(sample, t, obs_cond)
                sample = self.scheduler.step(
                    model_output=noise_pred, timestep=t, sample=sample, generator=step_generator
                )
        return sample.float().cpu().numpy()

    # Whether `sample_chunk` runs the UNet as a TorchScript trace on the CPU, and after how
    # many chunks: the trace costs about 0.1 s of CPU, what two or three chunks of 16 rows
    # save at the demo's size, so a run of one or two chunks runs the module itself.
    trace_unet = True
    trace_after_chunks = 2

    def _denoiser(self, sample: torch.Tensor, timestep: torch.Tensor, cond: torch.Tensor) -> Any:
        """The UNet as `sample_chunk` calls it, `(sample, timestep, global_cond)`: on the
        CPU, once `trace_after_chunks` chunks ran, its TorchScript trace (the same aten
        calls without the Python of every layer and op: about 1.5x less CPU per call at the
        demo's size); elsewhere the module itself, as for a module with forward hooks, which
        a trace would skip.

        The trace is of a function that calls the module, so that no script module is
        built per submodule (a module's trace costs several times more), and it runs with
        the executor's optimisations off (`sample_chunk`): no profiling runs, no fuser, so
        the recorded aten calls run as they are and give the module's results bit for bit.
        Its constants are the module's parameters themselves (in-place changes show) and it
        serves any batch size."""
        unet = self.noise_pred_net
        if (
            not self.trace_unet
            or self.inference_count <= self.trace_after_chunks
            or unet._forward_hooks
            or unet._forward_pre_hooks
            or self.device.type != "cpu"
            or torch.is_grad_enabled()
        ):
            return unet
        if self._traced is None or self._traced[0] is not unet:
            with _TRACING:  # two lanes may get here at once: one traces, both use it
                if self._traced is None or self._traced[0] is not unet:
                    self._traced = (unet, _trace(unet, (sample, timestep, cond)))
        return self._traced[1]

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_traced": None}  # a trace is remade, not pickled


# Held while a trace is recorded: its parameters' requires_grad is off meanwhile.
_TRACING = threading.Lock()


def _trace(module: nn.Module, example: tuple[torch.Tensor, ...]) -> Any:
    """The TorchScript trace of a function calling `module` on `example`. A graph may not
    hold a constant that requires grad, so the parameters do not while it is recorded."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 names jit
            return torch.jit.trace(lambda *args: module(*args), example, check_trace=False)
    finally:
        for p in params:
            p.requires_grad_(True)
