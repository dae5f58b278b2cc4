"""`read_torch_file`: a torch.save file read without torch gives what torch.load gives, with
tensors as their shape and dtype; anything outside the allow-list is refused unrun."""

from __future__ import annotations

import collections
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from dexdash.errors import CheckpointError
from dexdash.policy.agents.files import demo_checkpoint_path
from dexdash.policy.agents.loader import read_agent_info
from dexdash.policy.checkpoint.file import load_checkpoint, read_checkpoint
from dexdash.policy.checkpoint.torch_file import (
    ArchiveTooLarge,
    TensorStub,
    UnsafePickleError,
    check_archive,
    read_torch_file,
)
from tests.helpers.policies import claim_member_size, write_bc_checkpoint


def _same(stubbed, loaded, path="") -> None:
    """`stubbed` is `loaded` with every tensor replaced by its TensorStub."""
    if isinstance(loaded, torch.Tensor):
        assert isinstance(stubbed, TensorStub), path
        assert stubbed.shape == tuple(loaded.shape), path
        assert stubbed.dtype == str(loaded.dtype).removeprefix("torch."), path
        assert stubbed.numel() == loaded.numel()
    elif isinstance(loaded, dict):
        assert type(stubbed) is type(loaded) and list(stubbed) == list(loaded), path
        for key in loaded:
            _same(stubbed[key], loaded[key], f"{path}/{key}")
    elif isinstance(loaded, list | tuple):
        assert len(stubbed) == len(loaded), path
        for a, b in zip(stubbed, loaded, strict=True):
            _same(a, b, path)
    else:
        assert stubbed == loaded, path


def _objects() -> dict:
    return {
        "f64": torch.zeros(3, 4, dtype=torch.float64),
        "param": torch.nn.Parameter(torch.ones(2)),
        "view": torch.arange(10)[2:5],
        "half": torch.zeros(2, dtype=torch.float16),
        "bf16": torch.zeros(2, dtype=torch.bfloat16),
        "bool": torch.zeros(2, dtype=torch.bool),
        "state_dict": torch.nn.Linear(2, 3).state_dict(),
        "ordered": collections.OrderedDict(x=torch.arange(5)),
        "bytes": b"\x00\xffxy",
        "set": {1, 2},
        "complex": 1 + 2j,
        "config": '{"algo_name": "bc"}',
        "nested": [{"a": 1.5, "b": None, "c": (1, "two")}],
    }


@pytest.mark.parametrize("zip_format", [True, False], ids=["zip", "legacy"])
def test_it_reads_what_torch_load_reads(tmp_path, zip_format):
    path = tmp_path / "objects.pth"
    torch.save(_objects(), path, _use_new_zipfile_serialization=zip_format)
    _same(read_torch_file(path), torch.load(path, weights_only=True))


def test_the_bundled_demo_reads_like_torch_load():
    path = demo_checkpoint_path()
    _same(read_torch_file(path), torch.load(path, weights_only=True))


class _WritesMarker:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "pwned"))


@pytest.mark.parametrize(
    ("value", "named"),
    [(np.zeros(3), "numpy"), (collections.Counter("ab"), "collections.Counter")],
)
def test_globals_outside_the_allow_list_are_refused(tmp_path, value, named):
    path = tmp_path / "bad.pth"
    torch.save({"x": value}, path)
    with pytest.raises(UnsafePickleError, match=named):
        read_torch_file(path)


def test_a_hostile_pickle_is_refused_and_nothing_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pth"
    torch.save({"model": _WritesMarker(marker), "algo_name": "bc"}, path)
    with pytest.raises(CheckpointError, match="refused and nothing in it ran") as err:
        read_checkpoint(path)
    assert "it references builtins." in str(err.value)  # it names what the file references
    assert not marker.exists()


def test_not_a_torch_file(tmp_path):
    path = tmp_path / "junk.pth"
    path.write_bytes(b"PK\x03\x04 but not a zip archive")
    with pytest.raises(CheckpointError, match="not a torch checkpoint file"):
        read_checkpoint(path)


def test_a_checkpoint_is_checked_without_importing_torch():
    code = (
        "import sys; from dexdash.policy.agents.loader import read_agent_info; "
        "info = read_agent_info('demo'); "
        "print(info.algo_name, info.env_metadata['env_name'], 'torch' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True,
        cwd=Path(__file__).parents[2],
    )  # fmt: skip
    assert out.stdout.split() == ["diffusion_policy", "lift_box", "False"]


def test_read_agent_info_checks_the_config(dp_path, bc_path):
    info = read_agent_info(dp_path)
    assert info.algo_name == "diffusion_policy" and info.obs_keys
    with pytest.raises(CheckpointError, match="exceed the 20 training timesteps"):
        read_agent_info(dp_path, dp_eval_steps=21)
    with pytest.raises(CheckpointError, match="dp_eval_steps only applies to diffusion"):
        read_agent_info(bc_path, dp_eval_steps=2)
    with pytest.raises(CheckpointError, match=r"policy server .* cannot be reached"):
        read_agent_info("ws://127.0.0.1:1")


@pytest.mark.parametrize(
    ("suffix", "named"),
    [("/data.pkl", "its pickle .* the bound is 268435456 bytes"), ("/data/0", "20 times")],
)
def test_a_zip_bomb_is_refused_from_its_central_directory_unread(tmp_path, suffix, named):
    """Members that claim to expand to gigabytes are refused by their headers: the error is
    the bound's, not the failure reading such a member would give."""
    path = claim_member_size(write_bc_checkpoint(tmp_path / "bomb.pth"), suffix, 4 * 10**9)
    for read in (read_checkpoint, load_checkpoint):
        with pytest.raises(CheckpointError, match=f"refused unread: .*{named}"):
            read(path)
    with pytest.raises(ArchiveTooLarge, match=named):
        read_torch_file(path)


def test_a_deflated_bomb_is_refused(tmp_path):
    path = tmp_path / "deflated.pth"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("archive/data.pkl", pickle.dumps({"config": "{}"}))
        archive.writestr("archive/data/0", bytes(64 * 2**20))  # 64 MB of zeros: 64 kB stored
    with pytest.raises(CheckpointError, match="member 'archive/data/0' expands to 67108864"):
        read_checkpoint(path)


def test_real_checkpoints_are_within_the_bounds(tmp_path):
    path = write_bc_checkpoint(tmp_path / "bc.pth")
    with zipfile.ZipFile(path) as archive:
        check_archive(archive)
    with zipfile.ZipFile(demo_checkpoint_path()) as archive:
        check_archive(archive)
