"""`dexdash.jobs.ray_wire`: which agents ship a file to the nodes, and a node's cache of
shipped files (real files; `get` stands for Ray's object fetch)."""

from __future__ import annotations

import hashlib
import re

import pytest

from dexdash.errors import DexdashError
from dexdash.jobs.ray_wire import ShippedFile, fetch_shipped, file_digest, shipped_agent


def test_an_agent_ships_the_file_it_names_and_nothing_else(tmp_path):
    checkpoint = tmp_path / "model.pth"
    assert shipped_agent(str(checkpoint)) == ("", checkpoint)
    demos = tmp_path / "demos.hdf5"
    assert shipped_agent(f"replay:{demos}") == ("replay:", demos)
    for agent in ("expert", "demo", "demo_vision", "ws://10.0.0.5:8000"):
        assert shipped_agent(agent) is None


def test_a_node_fetches_a_shipped_file_once_and_keeps_it_under_its_digest(tmp_path):
    data = b"checkpoint bytes" * 1000
    digest = hashlib.sha256(data).hexdigest()
    shipped = ShippedFile(digest=digest, name="model.pth", prefix="", data="ref-1")
    fetched: list[object] = []

    def get(ref: object) -> bytes:
        fetched.append(ref)
        return data

    path = fetch_shipped(shipped, get, cache_dir=tmp_path / "cache")
    assert path == tmp_path / "cache" / digest / "model.pth"
    assert path.read_bytes() == data and file_digest(path) == digest
    assert shipped.agent(path) == str(path)
    # Another actor of the node, another job with the same file: read from the cache.
    again = ShippedFile(digest=digest, name="model.pth", prefix="replay:", data="ref-2")
    assert fetch_shipped(again, get, cache_dir=tmp_path / "cache") == path
    assert fetched == ["ref-1"]
    assert again.agent(path) == f"replay:{path}"


def test_a_shipped_file_that_arrives_changed_is_not_kept(tmp_path):
    digest = hashlib.sha256(b"the original").hexdigest()
    shipped = ShippedFile(digest=digest, name="model.pth", prefix="", data=None)
    with pytest.raises(DexdashError, match=f"shipped as sha256 {digest} arrived with sha256 "):
        fetch_shipped(shipped, lambda ref: b"something else", cache_dir=tmp_path)
    assert not (tmp_path / digest / "model.pth").exists()
    bad = ShippedFile(digest="../../etc/passwd", name="x", prefix="", data=None)
    with pytest.raises(DexdashError, match=re.escape("digest is 64 hex digits; got '../../etc")):
        fetch_shipped(bad, lambda ref: b"", cache_dir=tmp_path)
    escape = ShippedFile(digest=digest, name="../model.pth", prefix="", data=None)
    with pytest.raises(DexdashError, match=re.escape("name is a file name; got '../model.pth'")):
        fetch_shipped(escape, lambda ref: b"", cache_dir=tmp_path)
