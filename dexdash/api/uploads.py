"""Uploaded checkpoints: kept under `runs/checkpoints/`, validated before they are accepted.

An upload is streamed to a hidden temporary file (refused past the size limit), opened with
the safe loader (`torch.load(weights_only=True)`: a file that would run code when unpickled
is refused and nothing in it runs) and checked to be a policy dexdash can evaluate; only then
is it moved to `<sha256[:12]>_<name>` with a JSON sidecar of what it is, so listing never
loads a checkpoint. The same bytes uploaded twice are kept once. Jobs name an upload as
`upload:<id>`; the server resolves it to the stored file.

A LeRobot pretrained policy folder is uploaded as a tar archive (`.tar`, `.tar.gz`, `.tgz`):
checked and extracted (`dexdash.policy.lerobot.archive`), its folder validated as a `.pth`
file is, and stored as the folder `<sha256[:12]>_<name>`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import time
from collections.abc import AsyncIterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from dexdash.errors import CheckpointError, DexdashError, SpecError
from dexdash.io.durable import replace_durably, write_text_durably
from dexdash.policy.agents.ref import UPLOAD_PREFIX, AgentRef
from dexdash.policy.base import CheckpointInfo
from dexdash.policy.lerobot.archive import (
    ARCHIVE_SUFFIXES,
    extract_policy_archive,
    is_archive_name,
)

__all__ = [
    "CHECKPOINTS_DIRNAME",
    "UPLOAD_PREFIX",
    "CheckpointRecord",
    "UploadTooLarge",
    "list_checkpoints",
    "resolve_upload",
    "save_upload",
]

CHECKPOINTS_DIRNAME = "checkpoints"
SUFFIXES = (".pth", ".pt")
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
_ID_RE = re.compile(r"[0-9a-f]{12}_[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


class UploadTooLarge(DexdashError):
    """The upload is larger than the server takes."""


@dataclass(frozen=True)
class CheckpointRecord:
    """One stored checkpoint: `agent` is what a job's `agent` field takes to run it."""

    id: str
    name: str
    agent: str
    size_bytes: int
    sha256: str
    algo_name: str
    env_name: str | None
    horizon: int | None
    uploaded_at: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _check_name(name: str) -> str:
    endings = (*SUFFIXES, *ARCHIVE_SUFFIXES)
    if not (_NAME_RE.fullmatch(name) and name.endswith(endings)) or ".." in name:
        raise SpecError(
            f"checkpoint name {name!r} is not allowed: give a file name of letters, digits, "
            f"'.', '_' and '-' (at most 100), ending in {' or '.join(SUFFIXES)} (a LeRobot "
            f"policy folder: a tar archive ending in {', '.join(ARCHIVE_SUFFIXES)})"
        )
    return name


def _validate(path: Path, name: str) -> CheckpointInfo:
    """What the checkpoint is, read safely without torch (its config and metadata checked;
    the weights load in a worker); a `CheckpointError` says what is wrong."""
    from dexdash.policy.agents.loader import read_agent_info

    try:
        info = read_agent_info(str(path))
    except CheckpointError as exc:
        # The message names the temporary file: say it with the name the client gave.
        message = str(exc).removeprefix(f"{exc.path}: ").replace(str(path), name)
        raise CheckpointError(name, message) from None
    return info


async def save_upload(
    checkpoints_dir: Path, name: str, chunks: AsyncIterator[bytes], *, max_bytes: int
) -> tuple[CheckpointRecord, bool]:
    """Store an uploaded checkpoint; returns its record and whether it is new."""
    import asyncio

    name = _check_name(name)
    checkpoints_dir.mkdir(parents=True, exist_ok=True)
    tmp = checkpoints_dir / f".upload-{os.getpid()}-{time.monotonic_ns()}.tmp"
    extracted = tmp.with_suffix(".d")
    digest = hashlib.sha256()
    size = 0
    try:
        with open(tmp, "wb") as f:
            async for chunk in chunks:
                size += len(chunk)
                if size > max_bytes:
                    raise UploadTooLarge(
                        f"the upload is larger than this server's limit of {max_bytes} bytes "
                        "(DEXDASH_MAX_UPLOAD_BYTES)"
                    )
                digest.update(chunk)
                f.write(chunk)
        if size == 0:
            raise CheckpointError(name, "is empty (0 bytes were uploaded)")
        checkpoint_id = f"{digest.hexdigest()[:12]}_{name}"
        path = checkpoints_dir / checkpoint_id
        if path.exists() and _sidecar(path).is_file():
            return _read_record(path), False
        stored = tmp
        if is_archive_name(name):  # a LeRobot policy folder
            stored = await asyncio.to_thread(extract_policy_archive, tmp, extracted, name=name)
        info = await asyncio.to_thread(_validate, stored, name)
        env_name = None if info.env_metadata is None else info.env_metadata.get("env_name")
        record = CheckpointRecord(
            id=checkpoint_id,
            name=name,
            agent=UPLOAD_PREFIX + checkpoint_id,
            size_bytes=size,
            sha256=digest.hexdigest(),
            algo_name=info.algo_name,
            env_name=env_name,
            horizon=info.horizon,
            uploaded_at=time.time(),
        )
        if stored is tmp:
            replace_durably(tmp, path)
        else:
            os.replace(stored, path)
        write_text_durably(_sidecar(path), json.dumps(record.as_dict(), indent=2) + "\n")
        return record, True
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        shutil.rmtree(extracted, ignore_errors=True)


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def _read_record(path: Path) -> CheckpointRecord:
    return CheckpointRecord(**json.loads(_sidecar(path).read_text()))


def list_checkpoints(checkpoints_dir: Path) -> list[CheckpointRecord]:
    """The stored checkpoints, newest first."""
    if not checkpoints_dir.is_dir():
        return []
    records = []
    for sidecar in checkpoints_dir.glob("*.json"):
        path = sidecar.with_name(sidecar.name[: -len(".json")])
        if _ID_RE.fullmatch(path.name) and path.exists():
            with contextlib.suppress(ValueError, TypeError, OSError):
                records.append(_read_record(path))
    return sorted(records, key=lambda r: r.uploaded_at, reverse=True)


def resolve_upload(checkpoints_dir: Path, ref: AgentRef) -> str:
    """An `upload:<id>` agent as the stored file's (or policy folder's) path (a SpecError
    when there is none)."""
    if ref.kind != "upload":
        raise ValueError(f"{ref.text!r} is not an upload:<id> agent")
    checkpoint_id = ref.target
    path = checkpoints_dir / checkpoint_id
    if not (_ID_RE.fullmatch(checkpoint_id) and path.exists()):
        known = [r.agent for r in list_checkpoints(checkpoints_dir)][:10]
        raise SpecError(
            f"--agent {ref.text!r}: no such uploaded checkpoint; uploaded: "
            f"{', '.join(known) if known else '(none)'} (see GET /api/checkpoints)"
        )
    return str(path.resolve())
