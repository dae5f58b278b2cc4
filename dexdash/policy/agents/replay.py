"""`replay:<dataset.hdf5>`: play the recorded actions of a dataset's demos back, open loop.

Episode `i` (counting every episode this policy has started, batch rows included) replays the
`i`-th demo in numeric order: the first `start_episode(n)` takes demos `0..n-1`, the next one
the following `n`, and so on. Starting an episode past the last demo is a DatasetError. Past
the end of its demo, a row holds the demo's last action (actions are absolute poses and joint
targets, so the robot stays where the demo left it); `on_end="error"` raises instead.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.errors import DatasetError, UnknownNameError
from dexdash.io.hdf5 import DatasetReader
from dexdash.policy.agents.ref import REPLAY_PREFIX
from dexdash.policy.base import CheckpointInfo, Observation, check_batch, check_row, check_seeds

ON_END = ("hold", "error")


class ReplayPolicy:
    """Replays demo actions, one demo per episode, in the dataset's demo order."""

    def __init__(self, path: str | os.PathLike, *, on_end: str = "hold") -> None:
        if on_end not in ON_END:
            raise UnknownNameError("on_end behaviour", on_end, ON_END)
        self.path = Path(path)
        self.on_end = on_end
        with DatasetReader(self.path) as reader:
            self.env_args = reader.env_args
            self.demo_names: tuple[str, ...] = tuple(reader.demo_names)
        if not self.demo_names:
            raise DatasetError(f"{self.path}: holds no demos to replay")
        self.next_episode = 0
        self._demos: list[str] = []
        self._actions: list[np.ndarray] = []
        self._steps: list[int] = []

    def seek_episode(self, index: int) -> None:
        """The next `start_episode` replays demo `index` first (the runner positions a
        replay so, whichever process runs episode `index`)."""
        self.next_episode = int(index)

    @property
    def current_demos(self) -> tuple[str, ...]:
        """The demo each row of the current batch replays."""
        return tuple(self._demos)

    def info(self) -> CheckpointInfo:
        return CheckpointInfo(
            source=f"{REPLAY_PREFIX}{self.path}",
            path=self.path,
            algo_name="replay",
            env_metadata=dict(self.env_args),
            obs_keys=(),
            horizon=None,
            shape_metadata={"ac_dim": ACTION_DIM},
            max_episodes=len(self.demo_names),
            batched=False,
        )

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        """Take the next `n` demos, one per row."""
        check_seeds(n, seeds)
        first, stop = self.next_episode, self.next_episode + n
        if stop > len(self.demo_names):
            raise DatasetError(
                f"{self.path}: out of demos; episodes {first}..{stop - 1} need demos beyond "
                f"the {len(self.demo_names)} it holds ({self.demo_names[0]}.."
                f"{self.demo_names[-1]})"
            )
        demos = list(self.demo_names[first:stop])
        self._actions = self._read_actions(demos)
        self.next_episode = stop
        self._demos = demos
        self._steps = [0] * n

    def _read_actions(self, demos: Sequence[str]) -> list[np.ndarray]:
        with DatasetReader(self.path) as reader:
            actions = [reader.episode(name, obs_keys=[]).actions for name in demos]
        for name, acts in zip(demos, actions, strict=True):
            if acts.shape[1] != ACTION_DIM or acts.shape[0] == 0:
                raise DatasetError(
                    f"{self.path} {name}: actions have shape {acts.shape}; "
                    f"replay needs at least one {ACTION_DIM}-dim action"
                )
        return [np.asarray(a, dtype=np.float64) for a in actions]

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        """Replay demo `index` in row `row` from its first action; the other rows go on."""
        row = check_row("ReplayPolicy", len(self._demos), row)
        if not 0 <= index < len(self.demo_names):
            raise DatasetError(
                f"{self.path}: out of demos; episode {index} needs a demo beyond the "
                f"{len(self.demo_names)} it holds"
            )
        name = self.demo_names[index]
        self._actions[row] = self._read_actions([name])[0]
        self._demos[row] = name
        self._steps[row] = 0

    def __call__(self, obs: Observation) -> np.ndarray:
        return self.act_batch([obs])[0]

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        if not self._demos:
            raise DatasetError(f"{self.path}: call start_episode() before asking for actions")
        check_batch("ReplayPolicy", len(self._demos), obs_list)
        out = np.empty((len(self._demos), ACTION_DIM))
        for row, (name, actions) in enumerate(zip(self._demos, self._actions, strict=True)):
            step = self._steps[row]
            if step >= len(actions) and self.on_end == "error":
                raise DatasetError(
                    f"{self.path} {name}: step {step} is past the end of the demo "
                    f"({len(actions)} actions)"
                )
            out[row] = actions[min(step, len(actions) - 1)]
            self._steps[row] = step + 1
        return out
