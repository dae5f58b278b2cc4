"""Round trips with the real robomimic 0.3.0 from PyPI, run live.

robomimic trains BC and BC-RNN with its own `train.py` on a `dexdash collect` dataset and
acts on the dataset's observations; dexdash loads those checkpoints and must act the same.
dexdash trains BC in robomimic 0.3's form; robomimic's `policy_from_checkpoint` loads it and
must act as dexdash does. `.ci/run` installs robomimic (`pip install --no-deps
robomimic==0.3.0`, then the imports it needs that dexdash does not: `termcolor psutil
matplotlib six`) and sets DEXDASH_REQUIRE_ROBOMIMIC, so there these tests cannot be skipped.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dexdash.policy import load_agent
from dexdash.policy.train import train
from tests.helpers.robomimic import dexdash_actions, run_generator


def _robomimic_version() -> str | None:
    try:
        return importlib.metadata.version("robomimic")
    except importlib.metadata.PackageNotFoundError:
        return None


VERSION = _robomimic_version()
if VERSION is None and os.environ.get("DEXDASH_REQUIRE_ROBOMIMIC"):
    raise RuntimeError("DEXDASH_REQUIRE_ROBOMIMIC is set but robomimic is not installed")
pytestmark = pytest.mark.skipif(
    VERSION is None,
    reason="robomimic 0.3.0 is not installed "
    "(pip install --no-deps robomimic==0.3.0 && pip install termcolor psutil matplotlib six)",
)


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    assert VERSION is not None and VERSION.startswith("0.3."), f"robomimic {VERSION}"
    root = tmp_path_factory.mktemp("robomimic")
    cmd = [sys.executable, "-m", "dexdash", "collect", "--task", "lift_box", "--n", "6"]
    cmd += ["--seed", "0", "--out", str(root / "lift_box_6.hdf5")]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    return root


def _actions(npz: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    with np.load(npz) as data:
        obs = {k.removeprefix("obs/"): data[k] for k in data if k.startswith("obs/")}
        return obs, data["actions"]


def test_robomimic_trained_bc_and_bc_rnn_act_the_same_in_dexdash(work):
    out = work / "fixtures"
    args = ["generate", "--robomimic", "0.3", "--out", str(out), "--work-dir", str(work / "runs")]
    args += ["--dataset", str(work / "lift_box_6.hdf5"), "--torchvision-stub", str(work / "stub")]
    run_generator(args, cwd=work)
    torch.set_num_threads(1)
    for case in ("v03_bc", "v03_bc_rnn"):
        meta = json.loads((out / case / "meta.json").read_text())
        assert meta["versions"]["robomimic"] == VERSION
        with np.load(out / case / "obs.npz") as obs, np.load(out / case / "actions.npz") as acts:
            expected = acts["actions"]
            seeds = [ep["torch_seed"] for ep in meta["rollout"]["episodes"]]
            actions = dexdash_actions(out / case / "model.pth", dict(obs), seeds)
        diff = np.abs(actions - expected).max()
        assert diff <= 1e-6, f"{case}: max |dexdash - robomimic| = {diff:.3g}"


def test_dexdash_trained_bc_acts_the_same_in_robomimic(work):
    dataset = work / "lift_box_6.hdf5"
    with pytest.warns(UserWarning, match="does not normalise actions"):  # lift_box's z > 1
        result = train(
            dataset=dataset,
            algo="bc",
            out=work / "dexdash_bc.pth",
            epochs=3,
            batch_size=32,
            progress=False,
            config_overrides={"algo": {"actor_layer_dims": [32, 32]}},
            robomimic_version="0.3",
        )
    npz = work / "robomimic_actions.npz"
    args = ["act", "--robomimic", "0.3", "--checkpoint", str(result.path)]
    args += ["--dataset", str(dataset), "--out", str(npz), "--torchvision-stub", str(work / "stub")]
    run_generator(args, cwd=work)
    obs, expected = _actions(npz)
    torch.set_num_threads(1)
    actions = dexdash_actions(result.path, obs, [0, 1])
    assert actions.shape == expected.shape == (2, 40, 46)
    diff = np.abs(actions - expected).max()
    assert diff <= 1e-6, f"max |dexdash - robomimic| = {diff:.3g}"
    # Not a constant policy: the two sides agree on actions that move.
    assert np.ptp(expected[:, :, :14], axis=1).max() > 1e-3
    policy, _ = load_agent(result.path, device="cpu")
    assert policy.spec.obs_normalizer.float64_first  # 0.3 normalises in float64
