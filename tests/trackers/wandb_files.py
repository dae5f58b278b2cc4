"""The records of a W&B run file (`run-<id>.wandb`, what an offline run writes and `wandb
sync` uploads), read with wandb's own protobuf messages.

The file is a LevelDB log: a 7-byte header (":W&B", a 2-byte magic, a version byte), then
32 KiB blocks of chunks, each a 7-byte header (checksum, 2-byte length, type: full, first,
middle, last) and its bytes; a block's tail shorter than a header is padding. wandb 0.32
reads it only in its Go core, so the format is read here.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

BLOCK = 32 * 1024
HEADER = 7
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def read_records(path: Path) -> list[Any]:
    """The run file's records, as `wandb_internal_pb2.Record`s."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path} is no W&B run file"
    records, pending, offset = [], b"", HEADER
    while offset + HEADER <= len(data):
        left_in_block = BLOCK - offset % BLOCK
        if left_in_block < HEADER:
            offset += left_in_block
            continue
        _checksum, length, kind = struct.unpack("<IHB", data[offset : offset + HEADER])
        chunk = data[offset + HEADER : offset + HEADER + length]
        offset += HEADER + length
        if kind in (FIRST, MIDDLE):
            pending += chunk
            continue
        if kind not in (FULL, LAST):
            break  # zeros past the last record
        record = wandb_internal_pb2.Record()
        record.ParseFromString(pending + chunk)
        records.append(record)
        pending = b""
    return records


def history(path: Path) -> list[dict[str, Any]]:
    """The run's logged rows (`run.log` calls), each by key."""
    rows = []
    for record in read_records(path):
        if record.WhichOneof("record_type") == "history":
            rows.append(
                {
                    i.key or "/".join(i.nested_key): json.loads(i.value_json)
                    for i in record.history.item
                }
            )
    return rows


def run_files(wandb_dir: Path) -> dict[str, list[Path]]:
    """The offline runs' files under `wandb_dir`, by run id, in the order they were made
    (a resumed run has one per time it was opened)."""
    out: dict[str, list[Path]] = {}
    for run_dir in sorted((wandb_dir / "wandb").glob("offline-run-*")):
        for run_file in run_dir.glob("run-*.wandb"):
            out.setdefault(run_file.stem.removeprefix("run-"), []).append(run_file)
    return out


def run_named(wandb_dir: Path, name: str) -> Path:
    """The run file of the one offline run called `name`."""
    found = [
        path
        for paths in run_files(wandb_dir).values()
        for path in paths
        if any(
            r.WhichOneof("record_type") == "run" and r.run.display_name == name
            for r in read_records(path)
        )
    ]
    assert len(found) == 1, f"{len(found)} offline runs called {name!r} under {wandb_dir}"
    return found[0]
