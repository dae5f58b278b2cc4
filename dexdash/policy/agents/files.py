"""The local file of a checkpoint agent, one way per kind: the bundled demo's asset, a path
as given, a download (URLs and `hf://` files, cached), a LeRobot policy repository's
snapshot in the local Hugging Face cache (`hf://<owner>/<repo>[@<rev>]`, never downloaded);
an uploaded checkpoint is refused (only the server it was uploaded to runs it)."""

from __future__ import annotations

import importlib.resources
import os
from collections.abc import Callable
from pathlib import Path

from dexdash.errors import CheckpointError
from dexdash.policy.agents.ref import AGENT_FORMS, DEMO, DEMO_FILES, AgentRef

__all__ = ["FETCHERS", "demo_checkpoint_path", "fetch_checkpoint"]

Fetcher = Callable[[AgentRef, "str | os.PathLike | None", bool], Path]


def demo_checkpoint_path(name: str = DEMO) -> Path:
    """The checkpoint of a bundled demo (a name of `DEMO_FILES`) inside the installed package."""
    if name not in DEMO_FILES:
        raise CheckpointError(name, f"not a bundled demo; the demos are {', '.join(DEMO_FILES)}")
    path = Path(str(importlib.resources.files("dexdash") / "assets" / DEMO_FILES[name]))
    if not path.is_file():
        raise CheckpointError(path, f"the bundled {name} checkpoint is missing from this install")
    return path


def _demo(ref: AgentRef, cache_dir: str | os.PathLike | None, progress: bool) -> Path:
    return demo_checkpoint_path(ref.target)


def _url(ref: AgentRef, cache_dir: str | os.PathLike | None, progress: bool) -> Path:
    from dexdash.policy.agents.download import download

    return download(ref.target, cache_dir=cache_dir, progress=progress)


def _hf(ref: AgentRef, cache_dir: str | os.PathLike | None, progress: bool) -> Path:
    from dexdash.policy.agents.download import hf_download

    return hf_download(ref.target, cache_dir=cache_dir)


def _hf_repo(ref: AgentRef, cache_dir: str | os.PathLike | None, progress: bool) -> Path:
    from dexdash.policy.lerobot.hub import snapshot_dir

    return snapshot_dir(ref.target)


def _upload(ref: AgentRef, cache_dir: str | os.PathLike | None, progress: bool) -> Path:
    raise CheckpointError(
        ref.text,
        "names a checkpoint uploaded to a dexdash server; only that server runs it "
        "(submit the job there, or give the checkpoint's file)",
    )


def _local(ref: AgentRef, cache_dir: str | os.PathLike | None, progress: bool) -> Path:
    path = Path(ref.target)
    if not path.exists():
        raise CheckpointError(
            ref.text, f"no such file; an agent is one of: {', '.join(AGENT_FORMS)}"
        )
    return path


# One per kind in `CHECKPOINT_KINDS`.
FETCHERS: dict[str, Fetcher] = {
    "checkpoint": _local,
    "demo": _demo,
    "url": _url,
    "hf": _hf,
    "hf_repo": _hf_repo,
    "upload": _upload,
}


def fetch_checkpoint(
    ref: AgentRef, *, cache_dir: str | os.PathLike | None = None, progress: bool = False
) -> Path:
    """The local file of a checkpoint agent: the bundled demo, a path, or a download (URLs
    and `hf://` files, cached)."""
    fetcher = FETCHERS.get(ref.kind)
    if fetcher is None:
        raise ValueError(f"{ref.text!r} is a {ref.kind} agent, not a checkpoint")
    return fetcher(ref, cache_dir, progress)
