"""The LeRobot policy fixtures (`tests/fixtures/lerobot/policies/<case>/`) as folders LeRobot
would have saved: an image case is committed without its ResNet-18's weights (45 MB), which
`tools/make_lerobot_policy_fixtures.py` set from a formula of their names
(`backbone_weight`) before LeRobot recorded its actions; `policy_dir` puts them back.
`cache_policy` puts a folder into a Hugging Face cache in the cache's own layout
(`models--<owner>--<repo>/blobs/<sha256>`, `snapshots/<commit>/<file>` linking to its blob,
`refs/<name>` holding the commit), as `hf download` leaves it."""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import shutil
from pathlib import Path
from types import ModuleType

import numpy as np

ROOT = Path(__file__).parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "lerobot"
POLICIES = FIXTURES / "policies"
_TOOL = ROOT / "tools" / "make_lerobot_policy_fixtures.py"


@functools.cache
def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("make_lerobot_policy_fixtures", _TOOL)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def upsample(image: np.ndarray) -> np.ndarray:
    """A source camera image as the image cases were fed it (`UPSAMPLE` times the size)."""
    return _tool().upsample(image)


def policy_dir(case: str, tmp_path: Path) -> Path:
    """The case's folder, complete: the committed one, or (an image case) a copy under
    `tmp_path` with the backbone's tensors added to `model.safetensors`."""
    folder = POLICIES / case
    listing = folder / "backbone.json"
    if not listing.is_file():
        return folder
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file

    tool = _tool()
    full = tmp_path / case
    shutil.copytree(folder, full, dirs_exist_ok=True)
    path = full / "model.safetensors"
    with safe_open(str(path), "np") as f:
        metadata = f.metadata()
    weights = load_file(str(path))
    for key, shape in json.loads(listing.read_text()).items():
        weights[key] = tool.backbone_weight(key, tuple(shape))
    save_file(weights, str(path), metadata=metadata)
    return full


def cache_policy(cache: Path, repo_id: str, folder: Path, *, commit: str, refs: list[str]) -> Path:
    """Put `folder`'s files into the cache `cache` as the snapshot `commit` of `repo_id`."""
    repo = cache / ("models--" + repo_id.replace("/", "--"))
    snapshot = repo / "snapshots" / commit
    (repo / "blobs").mkdir(parents=True, exist_ok=True)
    snapshot.mkdir(parents=True)
    for file in sorted(folder.iterdir()):
        data = file.read_bytes()
        blob = repo / "blobs" / hashlib.sha256(data).hexdigest()
        blob.write_bytes(data)
        os.symlink(os.path.relpath(blob, snapshot), snapshot / file.name)
    (repo / "refs").mkdir(exist_ok=True)
    for ref in refs:
        (repo / "refs" / ref).write_text(commit)
    return snapshot
