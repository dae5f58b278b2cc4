"""`dexdash.jobs.ray_wire`: which agents ship a file to the nodes, and a node's cache of
shipped files (real files; `get` stands for Ray's object fetch)."""

from __future__ import annotations

import hashlib
import os
import re
import threading
from pathlib import Path

import pytest

from dexdash.errors import DexdashError
from dexdash.jobs.ray_wire import (
    NODE_CACHE_ENV,
    ShippedFile,
    fetch_shipped,
    file_digest,
    node_cache_budget,
    prune_node_cache,
    shipped_agent,
)
from dexdash.policy.agents.download import CACHE_ENV, cached_path
from tests.helpers.hub import Answer, LoopbackHub


def test_an_agent_ships_the_file_it_names_and_nothing_else(tmp_path):
    checkpoint = tmp_path / "model.pth"
    assert shipped_agent(str(checkpoint)) == ("", checkpoint)
    demos = tmp_path / "demos.hdf5"
    assert shipped_agent(f"replay:{demos}") == ("replay:", demos)
    for agent in ("expert", "demo", "demo_vision", "demo_packaging", "ws://10.0.0.5:8000"):
        assert shipped_agent(agent) is None


def test_a_url_agent_ships_the_servers_checked_copy_and_is_never_fetched_here(
    tmp_path, monkeypatch
):
    """The server fetched a URL or `hf://` agent with its access checks at submit; shipping
    it reads that copy (or finds none) and never downloads without those checks."""
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    with LoopbackHub("127.0.0.1") as hub:
        hub.routes["/m.pth"] = Answer(body=b"weights")
        monkeypatch.setenv("HF_ENDPOINT", hub.url)
        hub.routes["/o/r/resolve/main/m.pth"] = Answer(body=b"weights")
        for agent, url in ((f"{hub.url}/m.pth", f"{hub.url}/m.pth"),
                           ("hf://o/r/m.pth", f"{hub.url}/o/r/resolve/main/m.pth")):  # fmt: skip
            prefix, path = shipped_agent(agent)
            assert (prefix, path) == ("", cached_path(url)) and not path.exists()
        assert hub.requests == []


def test_a_node_fetches_a_shipped_file_once_and_keeps_it_under_its_digest(tmp_path):
    data = b"checkpoint bytes" * 1000
    digest = hashlib.sha256(data).hexdigest()
    shipped = ShippedFile(digest=digest, name="model.pth", prefix="", data="ref-1")
    fetched: list[object] = []

    def get(ref: object) -> bytes:
        fetched.append(ref)
        return data

    path = fetch_shipped(shipped, get, cache_dir=tmp_path / "cache").path
    assert path == tmp_path / "cache" / digest / "model.pth"
    assert path.read_bytes() == data and file_digest(path) == digest
    assert shipped.agent(path) == str(path)
    # Another actor of the node, another job with the same file: read from the cache.
    again = ShippedFile(digest=digest, name="model.pth", prefix="replay:", data="ref-2")
    assert fetch_shipped(again, get, cache_dir=tmp_path / "cache").path == path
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


def _shipped(content: bytes) -> ShippedFile:
    return ShippedFile(hashlib.sha256(content).hexdigest(), "model.pth", "", content)


def _fetch(cache: Path, content: bytes, budget: int):
    return fetch_shipped(_shipped(content), lambda ref: ref, cache_dir=cache, budget_bytes=budget)


def _kept(cache: Path) -> set[bytes]:
    return {p.read_bytes() for p in cache.glob("*/model.pth")}


def test_the_node_cache_prunes_the_least_recently_used_copies_no_job_holds(tmp_path):
    cache = tmp_path / "cache"
    a, b, c, d = (bytes([k]) * 1000 for k in range(4))  # 1,000 bytes each; budget 2,500
    for content in (a, b):
        _fetch(cache, content, 2_500).release()
    os.utime(cache / f".{_shipped(a).digest}.lock", (1.0, 1.0))  # a: used long ago
    held_b = _fetch(cache, b, 2_500)  # b again: from the cache, now the newest
    assert _kept(cache) == {a, b}
    held_c = _fetch(cache, c, 2_500)  # 3,000 bytes: the oldest (a) goes
    assert _kept(cache) == {b, c}
    # Over budget with every copy held: nothing is taken from a job that uses it.
    held_d = _fetch(cache, d, 2_500)
    assert _kept(cache) == {b, c, d}
    for held in (held_b, held_c):
        held.release()
    assert sorted(prune_node_cache(cache, 2_500)) == [_shipped(b).digest]
    assert _kept(cache) == {c, d}
    held_d.release()
    # A pruned file is fetched again when a job needs it.
    again = _fetch(cache, a, 10_000)
    assert again.path.read_bytes() == a
    again.release()


def test_the_node_cache_budget_is_gigabytes_from_the_environment(monkeypatch):
    monkeypatch.delenv(NODE_CACHE_ENV, raising=False)
    assert node_cache_budget() == 20_000_000_000
    monkeypatch.setenv(NODE_CACHE_ENV, "0.5")
    assert node_cache_budget() == 500_000_000
    for bad in ("lots", "-1", "nan", "inf"):
        monkeypatch.setenv(NODE_CACHE_ENV, bad)
        with pytest.raises(DexdashError, match=r"\$DEXDASH_NODE_CACHE_GB is the gigabytes"):
            node_cache_budget()


def test_a_copy_a_job_holds_is_taken_again_by_another_job_at_once(tmp_path):
    cache = tmp_path / "cache"
    content = b"the same checkpoint, evaluated twice"
    first = _fetch(cache, content, 10_000)
    taken: list[object] = []
    # Another job of this actor (or another actor of the node) with the same file: its
    # fetch must not wait for the first job to be dropped.
    second = threading.Thread(
        target=lambda: taken.append(_fetch(cache, content, 10_000)), daemon=True
    )
    second.start()
    second.join(30)
    assert not second.is_alive(), "the second fetch waited for the first job's hold"
    (again,) = taken
    assert again.path == first.path and again.path.read_bytes() == content
    # Held twice: released once, still held.
    first.release()
    assert prune_node_cache(cache, 0) == []
    again.release()
    assert prune_node_cache(cache, 0) == [_shipped(content).digest]
