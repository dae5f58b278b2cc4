"""A LeRobot pretrained policy folder from a tar archive (`.tar`, `.tar.gz`, `.tgz`): how a
server takes one as an upload.

The archive holds the folder's files at its root or inside one top-level folder (`tar czf
policy.tgz -C outputs/train/checkpoints/last pretrained_model`). It is checked before
anything is written: only regular files and folders, relative names without `..`, at most
`MAX_MEMBERS` members and `MAX_EXPANSION` times the archive's bytes in all (a tar bomb is
refused unread); then extracted with tarfile's `data` filter.
"""

from __future__ import annotations

import tarfile
from pathlib import Path, PurePosixPath

from dexdash.errors import CheckpointError
from dexdash.policy.checkpoint.torch_file import MAX_EXPANSION
from dexdash.policy.lerobot.files import CONFIG_NAME

__all__ = ["ARCHIVE_SUFFIXES", "MAX_MEMBERS", "extract_policy_archive", "is_archive_name"]

ARCHIVE_SUFFIXES = (".tar.gz", ".tgz", ".tar")
MAX_MEMBERS = 1000


def is_archive_name(name: str) -> bool:
    """Whether `name` ends as a policy archive does."""
    return name.endswith(ARCHIVE_SUFFIXES)


def _checked_members(tar: tarfile.TarFile, *, name: str, size: int) -> list[tarfile.TarInfo]:
    members = tar.getmembers()
    if len(members) > MAX_MEMBERS:
        raise CheckpointError(name, f"holds {len(members)} members; at most {MAX_MEMBERS}")
    total = 0
    for member in members:
        path = PurePosixPath(member.name)
        if path.is_absolute() or ".." in path.parts:
            raise CheckpointError(name, f"has the member {member.name!r} outside its folder")
        if not (member.isfile() or member.isdir()):
            raise CheckpointError(
                name, f"has the member {member.name!r}, which is not a file or folder"
            )
        total += member.size
    if total > MAX_EXPANSION * size:
        raise CheckpointError(
            name,
            f"refused unread: its members add up to {total} bytes, more than {MAX_EXPANSION} "
            f"times its {size} stored bytes",
        )
    return members


def extract_policy_archive(archive: Path, dest: Path, *, name: str) -> Path:
    """Extract `archive` into the new folder `dest`; the policy folder inside it (`dest`
    or its one top-level folder), which holds `config.json`. `name` names the archive in
    errors."""
    try:
        with tarfile.open(archive, "r:*") as tar:
            members = _checked_members(tar, name=name, size=archive.stat().st_size)
            dest.mkdir(parents=True)
            tar.extractall(dest, members=members, filter="data")
    except (tarfile.TarError, EOFError, OSError) as exc:
        raise CheckpointError(name, f"cannot be read as a tar archive: {exc}") from None
    if (dest / CONFIG_NAME).is_file():
        return dest
    inner = [p for p in dest.iterdir() if p.is_dir()]
    if len(inner) == 1 and (inner[0] / CONFIG_NAME).is_file():
        return inner[0]
    raise CheckpointError(
        name,
        f"holds no LeRobot policy folder ({CONFIG_NAME} at its root or in its one top-level "
        "folder, as `save_pretrained` writes it)",
    )
