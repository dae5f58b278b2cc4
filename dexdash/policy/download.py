"""Fetch remote checkpoints once into a local cache: `http(s)://` URLs and `hf://` files.

The cache directory is the `cache_dir` argument, else `$DEXDASH_CACHE`, else
`~/.cache/dexdash`. URLs land in `<cache>/downloads/`, written to a temporary file and renamed
when complete, so a cached file is never partial; a cached URL is not fetched again. `hf://`
files go through `huggingface_hub.hf_hub_download` into `<cache>/hf/`.
"""

from __future__ import annotations

import hashlib
import http.client
import os
import tempfile
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from tqdm import tqdm

from dexdash.errors import CheckpointError
from dexdash.policy.agent_ref import HF_PREFIX

CACHE_ENV = "DEXDASH_CACHE"
_CHUNK = 1 << 20


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """`cache_dir`, else `$DEXDASH_CACHE`, else `~/.cache/dexdash`."""
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    return Path.home() / ".cache" / "dexdash"


def cached_path(url: str, cache_dir: str | os.PathLike | None = None) -> Path:
    """Where `url` is cached: `<cache>/downloads/<hash of url>-<file name>`."""
    name = Path(urllib.parse.urlparse(url).path).name or "checkpoint.pth"
    digest = hashlib.sha256(url.encode()).hexdigest()[:16]
    return cache_root(cache_dir) / "downloads" / f"{digest}-{name}"


def download(
    url: str,
    *,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    timeout_s: float = 60.0,
) -> Path:
    """The cached file of `url`, downloading it first (with a progress bar) if not cached."""
    target = cached_path(url, cache_dir)
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as out:
            try:
                response = urllib.request.urlopen(url, timeout=timeout_s)
            except urllib.error.HTTPError as exc:
                message = f"download failed: HTTP {exc.code} {exc.reason}"
                raise CheckpointError(url, message) from None
            except (urllib.error.URLError, OSError) as exc:
                reason = getattr(exc, "reason", exc)
                raise CheckpointError(url, f"download failed: {reason}") from None
            with response:
                length = response.headers.get("Content-Length")
                total = int(length) if length and length.isdigit() else None
                received = 0
                with tqdm(
                    total=total,
                    unit="B",
                    unit_scale=True,
                    desc=target.name.split("-", 1)[-1],
                    disable=not progress,
                ) as bar:
                    try:
                        while chunk := response.read(_CHUNK):
                            out.write(chunk)
                            received += len(chunk)
                            bar.update(len(chunk))
                    except (http.client.HTTPException, OSError) as exc:
                        raise CheckpointError(
                            url, f"download interrupted after {received} bytes: {exc!r}"
                        ) from None
            if total is not None and received != total:
                raise CheckpointError(url, f"download incomplete: got {received} of {total} bytes")
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def parse_hf(spec: str) -> tuple[str, str, str | None]:
    """`hf://<owner>/<repo>[@<revision>]/<file>` -> (repo_id, filename, revision)."""
    rest = spec[len(HF_PREFIX) :] if spec.startswith(HF_PREFIX) else spec
    parts = rest.split("/")
    if len(parts) < 3 or not all(parts):
        raise CheckpointError(spec, "expected hf://<owner>/<repo>[@<revision>]/<path/to/file.pth>")
    repo, revision = parts[1], None
    if "@" in repo:
        repo, revision = repo.split("@", 1)
    return f"{parts[0]}/{repo}", "/".join(parts[2:]), revision


def hf_download(spec: str, *, cache_dir: str | os.PathLike | None = None) -> Path:
    """The local file of `hf://<owner>/<repo>/<file>`, via `huggingface_hub.hf_hub_download`."""
    repo_id, filename, revision = parse_hf(spec)
    try:
        from huggingface_hub import hf_hub_download
    except ImportError:
        raise CheckpointError(
            spec, "hf:// agents need the huggingface_hub package (pip install huggingface_hub)"
        ) from None
    try:
        local = hf_hub_download(
            repo_id=repo_id,
            filename=filename,
            revision=revision,
            cache_dir=str(cache_root(cache_dir) / "hf"),
        )
    except Exception as exc:  # huggingface_hub raises many kinds (network, 404, auth, offline)
        first_line = (str(exc).strip().splitlines() or [""])[0]
        raise CheckpointError(
            spec, f"download from the Hugging Face Hub failed: {type(exc).__name__}: {first_line}"
        ) from None
    return Path(local)
