"""What crosses between the server and its Ray actors (`--backend ray`), and nothing else.

The server sends an actor a job's `RunPlan` (with the agent's file, when it names one, as a
`ShippedFile`) and the episode indices to run; the actor's `run` stream sends back, in
order of happening:

- `Frames`: the viewer datagrams its episodes published (capped at the feed's rate; the
  oldest are dropped when the server reads the stream slower than they come);
- `NeedIndex`: a batch row is free; the server answers with the next index, or None;
- `Ask`: an operator prompt of a real-robot episode (a `dexdash.rollout.operator.Operator`
  method and its arguments); the server answers with what its operator said;
- `Finished`: an episode's outcome (stats and trajectory arrays) and its video's bytes.

A `ShippedFile` is a server file (a checkpoint, a replay dataset) put once per job into
Ray's object store; a node keeps what it fetched in a cache named by the content's sha256
(`fetch_shipped`: `<digest>/<its name>`), so a node fetches a file once whatever the
number of actors and jobs on it. The cache is kept under `$DEXDASH_NODE_CACHE_GB`
(default 20 GB): after each fetch the least recently used copies go first, never one that
an actor's loaded job holds (`ShippedCopy`), so a long-lived cluster that evaluates many
checkpoints does not fill its nodes' disks.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.errors import DexdashError
from dexdash.io.durable import write_bytes_durably

if TYPE_CHECKING:
    from dexdash.rollout.planned import EpisodeOutcome

__all__ = [
    "NODE_CACHE_ENV",
    "Ask",
    "Finished",
    "Frames",
    "Message",
    "NeedIndex",
    "ShippedCopy",
    "ShippedFile",
    "fetch_shipped",
    "file_digest",
    "node_cache_budget",
    "node_cache_dir",
    "prune_node_cache",
    "shipped_agent",
]

NODE_CACHE_ENV = "DEXDASH_NODE_CACHE_GB"
DEFAULT_NODE_CACHE_GB = 20.0
_PRUNE_LOCK = ".prune.lock"


@dataclass(frozen=True)
class Frames:
    """Viewer datagrams (`dexdash.viz.channel` pose frames, observation frames) as the
    actor's feed sent them, oldest first."""

    datagrams: tuple[bytes, ...]


@dataclass(frozen=True)
class NeedIndex:
    """A row of the actor's batch is free: the server answers with an index or None."""


@dataclass(frozen=True)
class Ask:
    """An operator prompt: `Operator.<method>(*args)`, answered by the server's operator."""

    method: str
    args: tuple[Any, ...]


@dataclass(frozen=True)
class Finished:
    """An episode ended: its outcome (`episode_video` is None: the bytes are in `video`)."""

    outcome: EpisodeOutcome
    video: bytes | None


Message = Frames | NeedIndex | Ask | Finished


@dataclass(frozen=True)
class ShippedFile:
    """A file of the server's that the actors' nodes need: its content's sha256, its name
    on the server ("model.pth": a node's copy has the same, so that errors name it), the
    prefix that makes the agent string of its copy ("replay:" or ""), and the Ray object
    that holds its bytes."""

    digest: str
    name: str
    prefix: str
    data: Any  # a ray.ObjectRef of the bytes: resolved only by a node that lacks them

    def agent(self, path: Path) -> str:
        """The agent string of the file's copy at `path`."""
        return f"{self.prefix}{path}"


def file_digest(path: Path) -> str:
    """The sha256 of the file at `path`, in hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def shipped_agent(agent: str) -> tuple[str, Path] | None:
    """The file on the server that the agent string `agent` names, with the prefix of its
    agent string: a checkpoint ("", its path; a URL or `hf://` file: the copy the server
    fetched, with its checks, when the job was submitted; it is never fetched here), a
    replay dataset ("replay:", its path); None when the agent needs no file from the server
    (the bundled demos ship with dexdash, the expert is code, a policy server is reached
    over the network)."""
    from dexdash.policy.agents.ref import AgentRef

    ref = AgentRef.parse(agent)
    if ref.kind == "checkpoint":
        return "", Path(ref.target)
    if ref.kind == "replay":
        return "replay:", Path(ref.target)
    if ref.kind in ("url", "hf"):
        from dexdash.policy.agents.download import cached_path, hf_url

        return "", cached_path(ref.target if ref.kind == "url" else hf_url(ref.target))
    return None


def node_cache_dir() -> Path:
    """Where this node keeps the files it was shipped (one directory per Unix user, as
    the processes of several users may run actors on one machine)."""
    return Path(tempfile.gettempdir()) / f"dexdash-shipped-{os.getuid()}"


class ShippedCopy:
    """A node's copy of a shipped file, held while a job uses it: the cache never prunes a
    held copy (a shared lock on its digest). `release()` when the job is dropped."""

    def __init__(self, path: Path, lock: Any) -> None:
        self.path = path
        self._lock = lock

    def release(self) -> None:
        self._lock.close()

    def __repr__(self) -> str:
        held = "released" if self._lock.closed else "held"
        return f"ShippedCopy({str(self.path)!r}, {held})"


def node_cache_budget() -> int:
    """The bytes a node's cache of shipped files may keep: `$DEXDASH_NODE_CACHE_GB` (a
    number of gigabytes, default 20)."""
    given = os.environ.get(NODE_CACHE_ENV, "").strip()
    if not given:
        return int(DEFAULT_NODE_CACHE_GB * 1e9)
    try:
        gigabytes = float(given)
    except ValueError:
        gigabytes = -1.0
    if not gigabytes >= 0 or gigabytes == float("inf"):
        raise DexdashError(
            f"${NODE_CACHE_ENV} is the gigabytes a node may keep of shipped files, a number "
            f">= 0; got {given!r}"
        )
    return int(gigabytes * 1e9)


def fetch_shipped(
    shipped: ShippedFile,
    get: Callable[[Any], bytes],
    *,
    cache_dir: Path | None = None,
    budget_bytes: int | None = None,
) -> ShippedCopy:
    """This node's copy of `shipped` in `cache_dir` (default: `node_cache_dir()`), fetched
    with `get(shipped.data)` the first time any actor of this node needs it (the others wait
    for that one, then read the copy), and held until `release()`. The content is checked
    against its digest before it is kept. A fetch prunes the cache to `budget_bytes`
    (default: `node_cache_budget()`)."""
    if len(shipped.digest) != 64 or any(c not in "0123456789abcdef" for c in shipped.digest):
        raise DexdashError(f"a shipped file's digest is 64 hex digits; got {shipped.digest!r}")
    if Path(shipped.name).name != shipped.name or shipped.name in ("", ".", ".."):
        raise DexdashError(f"a shipped file's name is a file name; got {shipped.name!r}")
    budget = node_cache_budget() if budget_bytes is None else budget_bytes
    directory = node_cache_dir() if cache_dir is None else cache_dir
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = directory / shipped.digest / shipped.name
    fetched = False
    # Three locks: the cache's (shared by fetches, exclusive for a prune, so a prune never
    # runs between a fetch and its hold), a fetch lock per digest (one actor fetches, the
    # others wait and read its copy), and a hold lock per digest (shared by every loaded
    # job that uses the copy; a prune deletes only what it can lock exclusively). A hold
    # never waits: only a prune takes that lock exclusively, and none runs meanwhile.
    with open(directory / _PRUNE_LOCK, "a") as prune_lock:
        fcntl.flock(prune_lock, fcntl.LOCK_SH)
        with open(directory / f".{shipped.digest}.fetch", "a") as fetch_lock:
            fcntl.flock(fetch_lock, fcntl.LOCK_EX)
            if not path.is_file():
                data = get(shipped.data)
                got = hashlib.sha256(data).hexdigest()
                if got != shipped.digest:
                    raise DexdashError(
                        f"the file shipped as sha256 {shipped.digest} arrived with sha256 "
                        f"{got} ({len(data)} bytes); it was not kept"
                    )
                write_bytes_durably(path, data)
                fetched = True
        hold = open(directory / f".{shipped.digest}.lock", "a")  # noqa: SIM115 (held on)
        try:
            fcntl.flock(hold, fcntl.LOCK_SH)
            os.utime(hold.fileno())  # its last use: the least recently used are pruned first
        except BaseException:
            hold.close()
            raise
    if fetched:
        prune_node_cache(directory, budget)
    return ShippedCopy(path, hold)


def prune_node_cache(directory: Path, budget_bytes: int) -> list[str]:
    """Delete the least recently used copies in `directory` until it keeps at most
    `budget_bytes`, skipping those held (`ShippedCopy`); the digests deleted."""
    with open(directory / _PRUNE_LOCK, "a") as prune_lock:
        fcntl.flock(prune_lock, fcntl.LOCK_EX)
        entries = []
        for entry in directory.iterdir():
            if not entry.is_dir() or len(entry.name) != 64:
                continue
            size = sum(f.stat().st_size for f in entry.iterdir() if f.is_file())
            lock_path = directory / f".{entry.name}.lock"
            used = lock_path.stat().st_mtime if lock_path.exists() else 0.0
            entries.append((used, entry, lock_path, size))
        total = sum(size for *_, size in entries)
        deleted = []
        for _, entry, lock_path, size in sorted(entries, key=lambda e: e[0]):
            if total <= budget_bytes:
                break
            with open(lock_path, "a") as lock:
                try:
                    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    continue  # a loaded job holds it
                shutil.rmtree(entry)
            total -= size
            deleted.append(entry.name)
        return deleted
