"""A LeRobot pretrained policy acting in dexdash, as LeRobot's `select_action` runs it.

Each step, a row's observation is mapped to LeRobot's features with the export's map
(`dexdash.io.lerobot_features.FeatureMap`: `observation.state` from the robot keys,
`observation.environment_state` from the task's object keys), normalised as the policy's
pre-processor says, and the action comes from the row's queue: a chunk's first
`n_action_steps` actions are queued when the queue is empty (rows whose queue is empty share
one forward). With ACT's `temporal_ensemble_coeff` every step predicts a chunk and the
row's ensemble gives the action. Actions are unnormalised as the post-processor says.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dexdash.errors import PolicyError
from dexdash.io.lerobot_features import ACTION, ENV_STATE, STATE, FeatureMap
from dexdash.policy.base import (
    Observation,
    check_batch,
    check_row,
    check_rows,
    check_seeds,
)
from dexdash.policy.device import resolve_device
from dexdash.policy.lerobot.act import ACT, TemporalEnsembler
from dexdash.policy.lerobot.files import WEIGHTS_NAME, LeRobotPolicyDir
from dexdash.policy.lerobot.normalize import Normalizer

__all__ = ["LeRobotPolicy"]

_PREFIX = "model."


class LeRobotPolicy:
    """A LeRobot ACT policy; rows are episodes run in lockstep (`dexdash.policy.base`)."""

    def __init__(
        self, policy_dir: LeRobotPolicyDir, *, device: str | torch.device | None = None
    ) -> None:
        from safetensors.torch import load_file

        self.dir = policy_dir
        self.config = policy_dir.config
        self.device = resolve_device(device)
        shapes = policy_dir.input_shapes
        self.model = ACT(
            self.config,
            state_dim=shapes[STATE][0],
            env_dim=shapes.get(ENV_STATE, (0,))[0],
            action_dim=46,
        )
        weights = load_file(str(policy_dir.path / WEIGHTS_NAME))
        state = {k[len(_PREFIX) :]: v for k, v in weights.items() if k.startswith(_PREFIX)}
        missing, unexpected = self.model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise PolicyError(
                f"{policy_dir.path / WEIGHTS_NAME}: the weights do not fit the config's ACT "
                f"(missing: {', '.join(missing) or 'none'}; unexpected: "
                f"{', '.join(unexpected) or 'none'})"
            )
        self.model.to(self.device).eval()
        self.normalizer = Normalizer(policy_dir.normalizer)
        self.unnormalizer = Normalizer(policy_dir.unnormalizer)
        self.n_action_steps = int(self.config["n_action_steps"])
        coeff = self.config.get("temporal_ensemble_coeff")
        self.ensemble_coeff = None if coeff is None else float(coeff)
        self._map: FeatureMap | None = None
        self.inference_count = 0
        self.start_episode(1)

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        """Start `n` episodes: empty queues (and ensembles). ACT samples nothing at
        inference, so `seeds` change nothing."""
        check_seeds(n, seeds)
        self._n = n
        self._queues: list[deque[Tensor]] = [deque() for _ in range(n)]
        self._ensembles = [self._ensembler() for _ in range(n)]

    def _ensembler(self) -> TemporalEnsembler | None:
        if self.ensemble_coeff is None:
            return None
        return TemporalEnsembler(self.ensemble_coeff, int(self.config["chunk_size"]))

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        row = check_row("LeRobotPolicy", self._n, row)
        self._queues[row] = deque()
        self._ensembles[row] = self._ensembler()

    def queued_actions(self, row: int) -> int:
        if self.ensemble_coeff is not None:
            return 0  # every step predicts a chunk
        return len(self._queues[check_row("LeRobotPolicy", self._n, row)])

    def __call__(self, obs: Observation) -> np.ndarray:
        return self.act_batch([obs])[0]

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        check_batch("LeRobotPolicy", self._n, obs_list)
        return self.act_rows(range(self._n), obs_list)

    def _features(self, obs_list: Sequence[Observation]) -> dict[str, Tensor]:
        """The rows' normalised input features, (B, d) each."""
        if self._map is None:
            first = {key: np.asarray(value)[None] for key, value in obs_list[0].items()}
            self._map = FeatureMap.of_observations(first)
        features: dict[str, Any] = {}
        rows = [self._map.to_features(obs) for obs in obs_list]
        for key, shape in self.dir.input_shapes.items():
            value = torch.from_numpy(np.stack([r[key] for r in rows]).astype(np.float32))
            if tuple(value.shape[1:]) != shape:
                raise PolicyError(
                    f"{self.dir.path}: {key} is {shape} for the policy but the env's "
                    f"observations make it {tuple(value.shape[1:])} (from "
                    f"{', '.join(self._map.env_keys) if key == ENV_STATE else 'the robot keys'})"
                )
            features[key] = self.normalizer.normalize(key, value).to(self.device)
        return features

    @torch.no_grad()
    def predict_chunk(self, obs_list: Sequence[Observation]) -> Tensor:
        """(B, chunk_size, 46) normalised actions for one observation per row."""
        self.inference_count += 1
        features = self._features(obs_list)
        return self.model(features.get(STATE), features.get(ENV_STATE)).cpu()

    def act_rows(self, rows: Sequence[int], obs_list: Sequence[Observation]) -> np.ndarray:
        rows = check_rows("LeRobotPolicy", self._n, rows, obs_list)
        if self.ensemble_coeff is not None:
            chunks = self.predict_chunk(obs_list)
            actions = []
            for row, chunk in zip(rows, chunks, strict=True):
                ensemble = self._ensembles[row]
                assert ensemble is not None
                actions.append(ensemble.update(chunk))
            normalized = torch.stack(actions)
        else:
            empty = [i for i, row in enumerate(rows) if not self._queues[row]]
            if empty:
                chunks = self.predict_chunk([obs_list[i] for i in empty])
                for i, chunk in zip(empty, chunks, strict=True):
                    self._queues[rows[i]].extend(chunk[: self.n_action_steps])
            normalized = torch.stack([self._queues[row].popleft() for row in rows])
        return self.unnormalizer.unnormalize(ACTION, normalized).numpy().astype(np.float64)
