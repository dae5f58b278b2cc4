"""`hf://<owner>/<repo>[@<revision>]`: a LeRobot pretrained policy repository of the Hugging
Face Hub, read from the local Hugging Face cache only.

Nothing is downloaded when a run starts: the snapshot is looked up with `huggingface_hub`'s
`snapshot_download(..., local_files_only=True)` in the cache `$HF_HUB_CACHE` names (else
`$HF_HOME/hub`, else `~/.cache/huggingface/hub`), in the cache's own layout
(`models--<owner>--<repo>/refs/<revision>`, `snapshots/<commit>/`). A repository that is not
there is refused with the path looked in and the command that fills it.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from dexdash.errors import CheckpointError

__all__ = ["HF_REPO_FORM", "hub_cache_dir", "is_repo_spec", "parse_repo_spec", "snapshot_dir"]

HF_PREFIX = "hf://"
HF_REPO_FORM = "hf://<owner>/<repo>[@<revision>]"
# The Hub's repository names: letters, digits, '-', '_' and '.', no '--' or '..'.
_NAME_RE = re.compile(r"(?!.*(--|\.\.))[A-Za-z0-9][A-Za-z0-9._-]{0,95}")


def is_repo_spec(text: str) -> bool:
    """Whether `text` is `hf://<owner>/<repo>[@<revision>]` (no file path after the repo)."""
    if not text.startswith(HF_PREFIX):
        return False
    parts = text[len(HF_PREFIX) :].split("/")
    return len(parts) == 2 and all(parts)


def parse_repo_spec(spec: str) -> tuple[str, str | None]:
    """`hf://<owner>/<repo>[@<revision>]` -> (repo_id, revision or None)."""
    if not is_repo_spec(spec):
        raise CheckpointError(spec, f"expected {HF_REPO_FORM}")
    owner, repo = spec[len(HF_PREFIX) :].split("/")
    revision = None
    if "@" in repo:
        repo, revision = repo.split("@", 1)
        if not (repo and revision):
            raise CheckpointError(spec, f"expected {HF_REPO_FORM}")
    bad = [name for name in (owner, repo) if not _NAME_RE.fullmatch(name)]
    if bad:
        raise CheckpointError(
            spec,
            f"{bad[0]!r} is not a Hub name (letters, digits, '-', '_' and '.', no '--' or "
            f"'..'); expected {HF_REPO_FORM}",
        )
    return f"{owner}/{repo}", revision


def hub_cache_dir() -> Path:
    """The Hugging Face cache as `huggingface_hub` finds it, read from the environment now."""
    for name in ("HF_HUB_CACHE", "HUGGINGFACE_HUB_CACHE"):
        if os.environ.get(name):
            return Path(os.environ[name]).expanduser()
    home = os.environ.get("HF_HOME") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "huggingface"
    )
    return Path(home).expanduser() / "hub"


def snapshot_dir(spec: str) -> Path:
    """The cached snapshot folder of `spec` (CheckpointError naming the cache and how to
    fill it when the repository or revision is not cached)."""
    repo_id, revision = parse_repo_spec(spec)
    cache = hub_cache_dir()
    fill = f"hf download {repo_id}" + (f" --revision {revision}" if revision else "")
    missing = CheckpointError(
        spec,
        f"{repo_id} at {revision or 'main'} is not in the local Hugging Face cache {cache} "
        f"(HF_HUB_CACHE); dexdash never downloads a policy when a run starts: fill the cache "
        f"with `{fill}` (`huggingface-cli download` in older huggingface_hub releases) "
        "with the same HF_HUB_CACHE",
    )
    try:
        from huggingface_hub import snapshot_download
        from huggingface_hub.errors import LocalEntryNotFoundError
    except ImportError:
        raise CheckpointError(
            spec, "hf:// agents need the huggingface_hub package (pip install huggingface_hub)"
        ) from None
    if not cache.is_dir():
        raise missing
    try:
        path = snapshot_download(
            repo_id, revision=revision, cache_dir=str(cache), local_files_only=True
        )
    except LocalEntryNotFoundError:
        raise missing from None
    return Path(str(path))
