"""A LeRobot pretrained policy acting in dexdash, as LeRobot's `select_action` runs it.

Each step, a row's observation is mapped to LeRobot's features with the export's map
(`dexdash.io.lerobot_features.FeatureMap`: `observation.state` from the robot keys,
`observation.environment_state` from the task's object keys, `observation.images.<camera>`
from `<camera>_image` as (3, H, W) floats in [0, 1]), normalised as the policy's
pre-processor says and added to the row's history of `n_obs_steps` (filled with copies of
the first observation of an episode). The action comes from the row's queue: when it is
empty the network predicts a chunk from the history and the chunk's window (ACT: its first
`n_action_steps`; diffusion: `n_action_steps` from the current step) is queued; rows whose
queue is empty share one forward. With ACT's `temporal_ensemble_coeff` every step predicts
a chunk and the row's ensemble gives the action. Actions are unnormalised as the
post-processor says. A diffusion row with a seed draws its noise from its own generator
(the same stream as LeRobot's after `torch.manual_seed(seed)`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dexdash.contract import ACTION_DIM
from dexdash.errors import CheckpointError, PolicyError
from dexdash.io.lerobot_features import ACTION, ENV_STATE, IMAGE_PREFIX, FeatureMap
from dexdash.policy.base import (
    Observation,
    check_batch,
    check_row,
    check_rows,
    check_seeds,
)
from dexdash.policy.device import resolve_device
from dexdash.policy.lerobot.act import ACT, TemporalEnsembler
from dexdash.policy.lerobot.diffusion import Diffusion
from dexdash.policy.lerobot.files import CONFIG_NAME, WEIGHTS_NAME, LeRobotPolicyDir
from dexdash.policy.lerobot.normalize import Normalizer

__all__ = ["NETWORKS", "LeRobotPolicy"]

# Each LeRobot type's network and the prefix of its weights in model.safetensors.
NETWORKS: dict[str, tuple[type[ACT] | type[Diffusion], str]] = {
    "act": (ACT, "model."),
    "diffusion": (Diffusion, "diffusion."),
}


class LeRobotPolicy:
    """A LeRobot ACT or diffusion policy; rows are episodes run in lockstep
    (`dexdash.policy.base`)."""

    # Calls for disjoint rows may run on two threads at once (`dexdash.rollout.lanes`): a
    # row's history, queue, ensemble and generator are its own, and the model is only read.
    concurrent_rows = True

    def __init__(
        self, policy_dir: LeRobotPolicyDir, *, device: str | torch.device | None = None
    ) -> None:
        from safetensors.torch import load_file

        self.dir = policy_dir
        self.config = policy_dir.config
        self.device = resolve_device(device)
        network, prefix = NETWORKS[policy_dir.type]
        try:
            self.model = network(self.config, inputs=policy_dir.input_shapes, action_dim=ACTION_DIM)
        except ValueError as exc:  # a setting the network cannot be built with
            raise CheckpointError(policy_dir.path / CONFIG_NAME, str(exc)) from None
        weights = load_file(str(policy_dir.path / WEIGHTS_NAME))
        state = {k[len(prefix) :]: v for k, v in weights.items() if k.startswith(prefix)}
        missing, unexpected = self.model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise PolicyError(
                f"{policy_dir.path / WEIGHTS_NAME}: the weights do not fit the config's "
                f"{policy_dir.type} network "
                f"(missing: {', '.join(missing) or 'none'}; unexpected: "
                f"{', '.join(unexpected) or 'none'})"
            )
        self.model.to(self.device).eval()
        self.normalizer = Normalizer(policy_dir.normalizer)
        self.unnormalizer = Normalizer(policy_dir.unnormalizer)
        coeff = self.config.get("temporal_ensemble_coeff")
        self.ensemble_coeff = None if coeff is None else float(coeff)
        self._map: FeatureMap | None = None
        self.inference_count = 0
        self.start_episode(1)

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        """Start `n` episodes: empty histories, queues (and ensembles); with `seeds`, each
        row's sampling noise from its own generator (ACT samples nothing)."""
        seeds = check_seeds(n, seeds)
        self._n = n
        self._history: list[deque[dict[str, Tensor]]] = [self._new_history() for _ in range(n)]
        self._queues: list[deque[Tensor]] = [deque() for _ in range(n)]
        self._ensembles = [self._ensembler() for _ in range(n)]
        self._generators = None if seeds is None else [_generator(s) for s in seeds]

    def _new_history(self) -> deque[dict[str, Tensor]]:
        return deque(maxlen=self.model.n_obs_steps)

    def _ensembler(self) -> TemporalEnsembler | None:
        if self.ensemble_coeff is None:
            return None
        return TemporalEnsembler(self.ensemble_coeff, int(self.config["chunk_size"]))

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        row = check_row("LeRobotPolicy", self._n, row)
        self._history[row] = self._new_history()
        self._queues[row] = deque()
        self._ensembles[row] = self._ensembler()
        if self._generators is not None:
            self._generators[row] = _generator(seed)

    def queued_actions(self, row: int) -> int:
        if self.ensemble_coeff is not None:
            return 0  # every step predicts a chunk
        return len(self._queues[check_row("LeRobotPolicy", self._n, row)])

    def __call__(self, obs: Observation) -> np.ndarray:
        return self.act_batch([obs])[0]

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        check_batch("LeRobotPolicy", self._n, obs_list)
        return self.act_rows(range(self._n), obs_list)

    def _features(self, obs_list: Sequence[Observation]) -> list[dict[str, Tensor]]:
        """Each row's normalised input features, (d,) each."""
        if self._map is None:
            first = {key: np.asarray(value)[None] for key, value in obs_list[0].items()}
            self._map = FeatureMap.of_observations(first)
        features: dict[str, Any] = {}
        rows = [self._map.to_features(obs) for obs in obs_list]
        for key, shape in self.dir.input_shapes.items():
            value = _feature(key, np.stack([r[key] for r in rows]))
            if tuple(value.shape[1:]) != shape:
                raise PolicyError(
                    f"{self.dir.path}: {key} is {shape} for the policy but the env's "
                    f"observations make it {tuple(value.shape[1:])} (from "
                    f"{self._sources(key)})"
                )
            features[key] = self.normalizer.normalize(key, value)
        return [{key: value[i] for key, value in features.items()} for i in range(len(rows))]

    def _sources(self, key: str) -> str:
        if key == ENV_STATE:
            return ", ".join(self._map.env_keys) if self._map else "(none)"
        if key.startswith(IMAGE_PREFIX):
            return f"{key[len(IMAGE_PREFIX) :]}_image, as (C, H, W)"
        return "the robot keys"

    @torch.no_grad()
    def predict_chunk(self, rows: Sequence[int]) -> Tensor:
        """(B, T, 46) normalised actions of `rows` from their histories."""
        self.inference_count += 1
        inputs = {
            key: torch.stack([torch.stack([step[key] for step in self._history[r]]) for r in rows])
            .to(self.device)
            for key in self.dir.input_shapes
        }  # fmt: skip
        generators = None
        if self._generators is not None:
            generators = [self._generators[r] for r in rows]
        return self.model.predict(inputs, generators).cpu()

    def act_rows(self, rows: Sequence[int], obs_list: Sequence[Observation]) -> np.ndarray:
        rows = check_rows("LeRobotPolicy", self._n, rows, obs_list)
        for row, features in zip(rows, self._features(obs_list), strict=True):
            history = self._history[row]
            history.extend([features] * ((history.maxlen or 1) if not history else 1))
        if self.ensemble_coeff is not None:
            chunks = self.predict_chunk(rows)
            actions = []
            for row, chunk in zip(rows, chunks, strict=True):
                ensemble = self._ensembles[row]
                assert ensemble is not None
                actions.append(ensemble.update(chunk))
            normalized = torch.stack(actions)
        else:
            empty = [row for row in rows if not self._queues[row]]
            if empty:
                chunks = self.predict_chunk(empty)
                for row, chunk in zip(empty, chunks, strict=True):
                    self._queues[row].extend(chunk[self.model.window])
            normalized = torch.stack([self._queues[row].popleft() for row in rows])
        return self.unnormalizer.unnormalize(ACTION, normalized).numpy().astype(np.float64)


def _feature(key: str, value: np.ndarray) -> Tensor:
    """A batch of one feature as the policy reads it: float32; a camera's (B, H, W, 3) uint8
    images as (B, 3, H, W) in [0, 1], as LeRobotDataset gives them."""
    if key.startswith(IMAGE_PREFIX):
        return torch.from_numpy(value).permute(0, 3, 1, 2).float() / 255
    return torch.from_numpy(value.astype(np.float32))


def _generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(seed))
