"""robomimic's `bc` policies at evaluation: MLP, Gaussian and GMM heads, and BC-RNN.

The networks carry robomimic's parameter names (`policy.nets.mlp._model.*`,
`policy.nets.decoder.nets.<output>.*`, `policy.nets.rnn.nets.*` for the RNN and its
`per_step_net`), so robomimic's checkpoints load unchanged; their sizes are read from the
state dict, which is the truth of what was trained. What is computed is what robomimic's
`RolloutPolicy` computes (see `dexdash.policy.algos.bc.config` for the variants):

- features: the normalised low-dim observations (`dexdash.policy.checkpoint.obs_spec`), float32,
  with the encoded images and point clouds in robomimic's key order when the policy reads
  them (`policy.nets.encoder`, `dexdash.policy.nn.obs_encoder`);
- MLP: Linear + ReLU for every hidden layer, the last one included, then one Linear per
  output; the action is `tanh` of the `action` output;
- Gaussian head (low-noise evaluation): `tanh(clamp(mean, -9, 9))`, nothing drawn;
- GMM head (low-noise evaluation): means `tanh(mean)`, every component's std 1e-4; a mode is
  drawn from `softmax(logits)` (`torch.multinomial`), then every component's sample
  (`torch.normal`), and the drawn mode's sample is the action: two draws per step, in that
  order, from the row's generator (seeded per episode by `start_episode(seeds=...)`, else
  torch's default generator, as robomimic draws);
- BC-RNN: the RNN runs one step per observation; its state is zero at the start of an
  episode and reset every `algo.rnn.horizon` steps, as robomimic trains it on sequences of
  that length; each step's output goes through the MLP (if any) and the head.

The action is the head's output unnormalised with the action stats (robomimic 0.5), float64.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from dexdash.errors import CheckpointError
from dexdash.policy.algos.bc.config import BCSettings, RNNSettings, bc_settings, layer_dims
from dexdash.policy.algos.step_inputs import (
    batch_inputs,
    cloud_generators,
    seeded_generators,
    step_inputs,
)
from dexdash.policy.base import Observation, check_batch, check_row, check_rows, check_seeds
from dexdash.policy.checkpoint.file import Checkpoint
from dexdash.policy.checkpoint.obs_spec import ObsSpec, obs_spec
from dexdash.policy.checkpoint.weights import load_weights
from dexdash.policy.device import resolve_device
from dexdash.policy.nn.obs_encoder import vision_encoder

__all__ = ["BCPolicy", "build_nets", "head_outputs"]

GAUSSIAN_MEAN_LIMIT = 9.0  # robomimic's GaussianActorNetwork clamps its mean to +-9
LOW_NOISE_STD = 1e-4  # the std robomimic gives every GMM component at low-noise evaluation
_MLP_KEY = re.compile(r"^policy\.nets\.mlp\._model\.(\d+)\.weight$")


class _MLP(nn.Module):
    """Linear + ReLU for each width (`_model` indices 0, 2, 4, ...: robomimic's MLP)."""

    def __init__(self, input_dim: int, layer_dims: Sequence[int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        dim = input_dim
        for width in layer_dims:
            layers += [nn.Linear(dim, width), nn.ReLU()]
            dim = width
        self._model = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._model(x)


class _Decoder(nn.Module):
    """One Linear per output (robomimic's ObservationDecoder: `nets.<output>`)."""

    def __init__(self, input_dim: int, outputs: Mapping[str, int]) -> None:
        super().__init__()
        self.nets = nn.ModuleDict(
            {name: nn.Linear(input_dim, dim) for name, dim in outputs.items()}
        )

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {name: net(x) for name, net in self.nets.items()}


class _RNN(nn.Module):
    """robomimic's RNN_Base: `nets` is the torch RNN, `per_step_net` the net after it."""

    def __init__(self, rnn: RNNSettings, input_dim: int, per_step_net: nn.Module) -> None:
        super().__init__()
        rnn_class = nn.LSTM if rnn.rnn_type == "LSTM" else nn.GRU
        self.nets = rnn_class(
            input_size=input_dim,
            hidden_size=rnn.hidden_dim,
            num_layers=rnn.num_layers,
            batch_first=True,
            bidirectional=rnn.bidirectional,
        )
        self.per_step_net = per_step_net


class _Actor(nn.Module):
    """The policy network, `policy.nets.*` of a robomimic bc checkpoint."""

    def __init__(
        self,
        settings: BCSettings,
        *,
        obs_dim: int,
        action_dim: int,
        layer_dims: Sequence[int],
    ) -> None:
        super().__init__()
        self.settings = settings
        self.action_dim = action_dim
        rnn = settings.rnn
        feat_dim = obs_dim
        if rnn is not None:
            feat_dim = rnn.hidden_dim * (2 if rnn.bidirectional else 1)
        nets: dict[str, nn.Module] = {}
        if layer_dims:
            nets["mlp"] = _MLP(feat_dim, layer_dims)
            feat_dim = layer_dims[-1]
        nets["decoder"] = _Decoder(feat_dim, head_outputs(settings, action_dim))
        if rnn is not None:
            per_step: nn.Module = nets["decoder"]
            if "mlp" in nets:
                per_step = nn.Sequential(nets["mlp"], nets["decoder"])
            nets["rnn"] = _RNN(rnn, obs_dim, per_step)
        self.nets = nn.ModuleDict(nets)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """The normalised actions (B, A) of the deterministic head (what training fits)."""
        return torch.tanh(self.head(features)["action"])

    def head(self, features: torch.Tensor) -> dict[str, torch.Tensor]:
        """The decoder's raw outputs for features (B, D) (after the RNN, if any)."""
        if "mlp" in self.nets:
            features = self.nets["mlp"](features)
        return cast(dict[str, torch.Tensor], self.nets["decoder"](features))

    def rnn_step(self, features: torch.Tensor, state: Any) -> tuple[dict[str, torch.Tensor], Any]:
        """One RNN step for features (B, D): the decoder's outputs and the new state."""
        rnn = cast(_RNN, self.nets["rnn"])
        output, state = rnn.nets(features[:, None, :], state)
        return cast(dict[str, torch.Tensor], rnn.per_step_net(output[:, 0])), state


def head_outputs(settings: BCSettings, action_dim: int) -> dict[str, int]:
    """The decoder outputs of a head and their sizes (robomimic's output names)."""
    if settings.head == "gaussian":
        return {"mean": action_dim, "scale": action_dim}
    if settings.head == "gmm":
        modes = int(settings.num_modes or 0)
        return {"mean": modes * action_dim, "scale": modes * action_dim, "logits": modes}
    return {"action": action_dim}


def _layer_dims(state: Mapping[str, Any]) -> list[int]:
    """The MLP's hidden widths, from the state dict (robomimic honours the config's
    `algo.actor_layer_dims`, but the weights are what was trained)."""
    found = sorted(
        (int(m.group(1)), key) for key in state if (m := _MLP_KEY.match(key)) is not None
    )
    return [int(state[key].shape[0]) for _, key in found]


def _rnn_sizes(state: Mapping[str, Any], rnn: RNNSettings) -> RNNSettings:
    """The RNN's hidden size and depth from its weights (`weight_hh_l<k>`)."""
    prefix = "policy.nets.rnn.nets."
    layers = sum(1 for key in state if re.fullmatch(rf"{re.escape(prefix)}weight_ih_l\d+", key))
    if layers == 0:
        return rnn
    hidden = int(state[f"{prefix}weight_hh_l0"].shape[1])
    gates = int(state[f"{prefix}weight_hh_l0"].shape[0]) // hidden
    kind = {4: "LSTM", 3: "GRU"}.get(gates, rnn.rnn_type)
    bidirectional = f"{prefix}weight_ih_l0_reverse" in state
    return RNNSettings(kind, rnn.horizon, hidden, layers, bidirectional)


def build_nets(
    config: Mapping[str, Any],
    *,
    obs_dim: int,
    action_dim: int,
    state: Mapping[str, Any] | None = None,
    encoder: nn.Module | None = None,
) -> nn.ModuleDict:
    """`nets` with robomimic's names (`policy.nets.*`), sized from `state` when given (a
    checkpoint's weights), else from the config (training). `encoder` (robomimic's
    `policy.nets.encoder`, an `ObservationGroupEncoder`) encodes vision keys into the
    `obs_dim` features; a low-dim policy needs none (robomimic's has no parameters)."""
    settings = bc_settings(config)
    if state is not None:
        hidden = _layer_dims(state)
        if settings.rnn is not None:
            settings = BCSettings(
                settings.head, settings.num_modes, _rnn_sizes(state, settings.rnn)
            )
        if settings.head == "gmm":
            logits = state.get("policy.nets.decoder.nets.logits.weight")
            if logits is not None:
                settings = BCSettings("gmm", int(logits.shape[0]), settings.rnn)
    else:
        hidden = layer_dims(config, allow_empty=settings.rnn is not None)
    actor = _Actor(settings, obs_dim=obs_dim, action_dim=action_dim, layer_dims=hidden)
    if encoder is not None:
        actor.nets["encoder"] = encoder
    return nn.ModuleDict({"policy": actor}).float()


class BCPolicy:
    """A robomimic bc policy (any head, with or without an RNN), one stream per batch row."""

    def __init__(
        self, nets: nn.ModuleDict, spec: ObsSpec, *, device: str | torch.device | None = None
    ) -> None:
        self.device = resolve_device(device)
        self.nets = nets.to(self.device).eval()
        self.actor = cast(_Actor, self.nets["policy"])
        self.settings = self.actor.settings
        self.spec = spec
        self.start_episode(1)

    @classmethod
    def from_checkpoint(
        cls, ckpt: Checkpoint, *, device: str | torch.device | None = None
    ) -> BCPolicy:
        spec = obs_spec(ckpt)
        # robomimic 0.5 wraps the weights ({"nets", "optimizers", ...}); 0.3 stores them bare.
        state = ckpt.model.get("nets", ckpt.model)
        if not isinstance(state, Mapping):
            raise CheckpointError(ckpt.path, f"model['nets'] is a {type(state).__name__}")
        try:
            nets = build_nets(
                ckpt.config,
                obs_dim=spec.obs_dim,
                action_dim=ckpt.action_dim,
                state=state,
                encoder=vision_encoder(spec),
            )
        except ValueError as exc:
            raise CheckpointError(ckpt.path, str(exc)) from None
        load_weights(ckpt, nets, state, "model")
        return cls(nets, spec, device=device)

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        """Start `n` episodes: RNN states zeroed, each row's draws from its own seed."""
        seeds = check_seeds(n, seeds)
        self._n = n
        self._generators: list[torch.Generator] | None = (
            None if seeds is None else seeded_generators(seeds)
        )
        self._steps = [0] * n
        self._rnn_state: Any = None
        self._cloud_rngs = cloud_generators(self.spec, seeds, n)

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        """Start a new episode in `row` only: its RNN state is zeroed at its next step (see
        `dexdash.policy.base.RowRestartPolicy`)."""
        row = check_row("BCPolicy", self._n, row)
        self._steps[row] = 0
        if self._generators is not None:
            self._generators[row] = seeded_generators([seed])[0]
        fresh = cloud_generators(self.spec, [seed], 1)
        if self._cloud_rngs is not None and fresh is not None:
            self._cloud_rngs[row] = fresh[0]

    def __call__(self, obs: Observation) -> np.ndarray:
        return self.act_batch([obs])[0]

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        check_batch("BCPolicy", self._n, obs_list)
        return self.act_rows(range(self._n), obs_list)

    @torch.no_grad()
    def act_rows(self, rows: Sequence[int], obs_list: Sequence[Observation]) -> np.ndarray:
        """The actions of `rows` only (see `dexdash.policy.base.RowSubsetPolicy`)."""
        rows = check_rows("BCPolicy", self._n, rows, obs_list)
        if self.spec.vision:
            inputs = batch_inputs(
                [
                    step_inputs(self.spec, o, self._cloud_rngs, i)
                    for i, o in zip(rows, obs_list, strict=True)
                ]
            )
            x = self.actor.nets["encoder"](*inputs.tensors(self.device))
        else:
            features = np.stack([self.spec.features(obs) for obs in obs_list])
            x = torch.as_tensor(features, device=self.device)
        out = self.actor.head(x) if self.settings.rnn is None else self._rnn_step(x, rows)
        actions = self._act(out, rows).float().cpu().numpy()
        return self.spec.action_normalizer.unnormalize(actions)

    def _rnn_step(self, x: torch.Tensor, rows: list[int]) -> dict[str, torch.Tensor]:
        rnn = self.settings.rnn
        assert rnn is not None
        # robomimic zeroes the state every `horizon` steps of an episode; each row counts its
        # own steps (a row restarted mid-batch is at another step than the others).
        if self._rnn_state is None:
            self._rnn_state = self._zero_state(self._n)
        states = self._rnn_state if isinstance(self._rnn_state, tuple) else (self._rnn_state,)
        reset = [i for i in rows if self._steps[i] % rnn.horizon == 0]
        for h in states:
            h[:, reset] = 0.0
        for i in rows:
            self._steps[i] += 1
        picked = tuple(h[:, rows] for h in states)
        out, new = self.actor.rnn_step(x, picked if len(picked) == 2 else picked[0])
        for h, h_new in zip(states, new if isinstance(new, tuple) else (new,), strict=True):
            h[:, rows] = h_new
        return out

    def _zero_state(self, batch: int) -> Any:
        rnn = self.settings.rnn
        assert rnn is not None
        layers = rnn.num_layers * (2 if rnn.bidirectional else 1)
        h = torch.zeros(layers, batch, rnn.hidden_dim, device=self.device)
        return (h, torch.zeros_like(h)) if rnn.rnn_type == "LSTM" else h

    def _act(self, out: dict[str, torch.Tensor], rows: list[int]) -> torch.Tensor:
        """The normalised actions (B, A) of the decoder's outputs for `rows`."""
        head = self.settings.head
        if head == "deterministic":
            return torch.tanh(out["action"])
        if head == "gaussian":
            limit = GAUSSIAN_MEAN_LIMIT
            return torch.tanh(torch.clamp(out["mean"], min=-limit, max=limit))
        return self._sample_gmm(out, rows)

    def _sample_gmm(self, out: dict[str, torch.Tensor], rows: list[int]) -> torch.Tensor:
        batch, action_dim = out["logits"].shape[0], self.actor.action_dim
        modes = out["logits"].shape[-1]
        means = torch.tanh(out["mean"].reshape(batch, modes, action_dim))
        scales = torch.ones_like(means) * LOW_NOISE_STD
        # torch.distributions.Categorical's probabilities (its logits normalised first).
        probs = torch.distributions.Categorical(logits=out["logits"]).probs
        picked = []
        for i in range(batch):
            g = None if self._generators is None else self._generators[rows[i]]
            mode = torch.multinomial(probs[i : i + 1], 1, True, generator=g)[0, 0]
            samples = torch.normal(means[i : i + 1], scales[i : i + 1], generator=g)
            picked.append(samples[0, mode])
        return torch.stack(picked)
