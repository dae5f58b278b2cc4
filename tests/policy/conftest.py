"""Fixtures of the policy tests; the helpers live in tests/helpers/policies.py."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.helpers.policies import write_bc_checkpoint, write_dataset, write_dp_checkpoint


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """The nets here are tiny: one intra-op thread is faster and leaves the other cores free."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    return write_dataset(tmp_path / "demos.hdf5")


@pytest.fixture
def dp_path(tmp_path: Path) -> Path:
    return write_dp_checkpoint(tmp_path / "dp.pth")


@pytest.fixture
def bc_path(tmp_path: Path) -> Path:
    return write_bc_checkpoint(tmp_path / "bc.pth")
