"""Running dexdash and the real robomimic on the same observations.

robomimic runs only in subprocesses, through `tests/fixtures/robomimic/make_robomimic_fixtures.py`
(which made the committed fixtures): it imports torchvision, which a stub stands in for where
the real one cannot be imported, and the stub must not leak into the test process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from dexdash.policy import load_agent

FIXTURES = Path(__file__).parents[1] / "fixtures" / "robomimic"
GENERATOR = FIXTURES / "make_robomimic_fixtures.py"


def load_fixture(folder: Path) -> tuple[dict, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A parity fixture's meta.json, obs.npz and actions.npz."""
    meta = json.loads((folder / "meta.json").read_text())
    with np.load(folder / "obs.npz") as obs, np.load(folder / "actions.npz") as actions:
        return meta, dict(obs), dict(actions)


def dexdash_actions(model: Path, obs: Mapping[str, np.ndarray], seeds: Sequence[int]) -> np.ndarray:
    """dexdash's actions (E, T, A) on observations `obs[key]` (E, T, D), episode e seeded
    `seeds[e]` (as robomimic's rollouts are: `torch.manual_seed` before the episode)."""
    policy, _ = load_agent(model, device="cpu")
    keys = [k for k in obs if not k.startswith("stacked")]
    episodes, steps = obs[keys[0]].shape[:2]
    out = []
    for e in range(episodes):
        policy.start_episode(1, seeds=[seeds[e]])
        out.append(np.stack([policy({k: obs[k][e, t] for k in keys}) for t in range(steps)]))
    return np.stack(out)


def run_generator(args: Sequence[str], *, cwd: Path, timeout: float = 300) -> str:
    """Run the fixture generator with this Python; its output, or AssertionError with it."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.run(
        [sys.executable, str(GENERATOR), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"make_robomimic_fixtures.py {' '.join(args)} failed:\n{output}"
    return output
