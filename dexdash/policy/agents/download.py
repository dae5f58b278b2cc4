"""Fetch remote checkpoints once into a local cache: `http(s)://` URLs and `hf://` files.

The cache directory is the `cache_dir` argument, else `$DEXDASH_CACHE`, else
`~/.cache/dexdash`. URLs land in `<cache>/downloads/`, written to a temporary file and renamed
when complete, so a cached file is never partial; a cached URL is not fetched again. `hf://`
files go through `huggingface_hub.hf_hub_download` into `<cache>/hf/`, unless the file is
cached already as its Hub URL (`hf_url`): a server fetches `hf://` files that way, as plain
URLs through its guarded opener, so that its workers read that copy and nothing else fetches.
"""

from __future__ import annotations

import hashlib
import http.client
import os
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import IO

from tqdm import tqdm

from dexdash.errors import CheckpointError, DexdashError
from dexdash.policy.agents.ref import HF_PREFIX

CACHE_ENV = "DEXDASH_CACHE"
HF_ENDPOINT_ENV = "HF_ENDPOINT"
HF_TOKEN_ENV = "HF_TOKEN"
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
    max_bytes: int | None = None,
    deadline_s: float | None = None,
    opener: urllib.request.OpenerDirector | None = None,
    validate: Callable[[Path], None] | None = None,
    headers: dict[str, str] | None = None,
) -> Path:
    """The cached file of `url`, downloading it first (with a progress bar) if not cached.

    `timeout_s` bounds each connect and read, `deadline_s` the whole download, `max_bytes`
    its size (announced or received); `opener` opens the URL (a server's guarded opener,
    `dexdash.api.access`); `validate(file)` must accept the complete file before it is
    cached; `headers` go with the request. Whatever fails, nothing is left in the cache.
    """
    target = cached_path(url, cache_dir)
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as out:
            _fetch(
                url, out, progress=progress, timeout_s=timeout_s, max_bytes=max_bytes,
                deadline_s=deadline_s, opener=opener, name=target.name.split("-", 1)[-1],
                headers=headers or {},
            )  # fmt: skip
        if validate is not None:
            validate(Path(tmp))
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def _too_large(url: str, size: int, max_bytes: int) -> CheckpointError:
    return CheckpointError(
        url, f"download refused: {size} bytes is more than the {max_bytes} this server takes"
    )


def _fetch(
    url: str,
    out: IO[bytes],
    *,
    progress: bool,
    timeout_s: float,
    max_bytes: int | None,
    deadline_s: float | None,
    opener: urllib.request.OpenerDirector | None,
    name: str,
    headers: dict[str, str],
) -> int:
    """Write the body of `url` to `out`; the number of bytes."""
    open_url = urllib.request.urlopen if opener is None else opener.open
    start = time.monotonic()
    try:
        response = open_url(urllib.request.Request(url, headers=headers), timeout=timeout_s)
    except urllib.error.HTTPError as exc:
        raise CheckpointError(url, f"download failed: HTTP {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        if isinstance(reason, DexdashError):  # the opener refused the address
            raise reason from None
        raise CheckpointError(url, f"download failed: {reason}") from None
    with response:
        length = response.headers.get("Content-Length")
        total = int(length) if length and length.isdigit() else None
        if max_bytes is not None and total is not None and total > max_bytes:
            raise _too_large(url, total, max_bytes)
        received = 0
        with tqdm(total=total, unit="B", unit_scale=True, desc=name, disable=not progress) as bar:
            try:
                while chunk := response.read(_CHUNK):
                    out.write(chunk)
                    received += len(chunk)
                    bar.update(len(chunk))
                    if max_bytes is not None and received > max_bytes:
                        raise _too_large(url, received, max_bytes)
                    if deadline_s is not None and time.monotonic() - start > deadline_s:
                        raise CheckpointError(
                            url, f"download took longer than {deadline_s:g} s; refused"
                        )
            except (http.client.HTTPException, OSError) as exc:
                raise CheckpointError(
                    url, f"download interrupted after {received} bytes: {exc!r}"
                ) from None
    if total is not None and received != total:
        raise CheckpointError(url, f"download incomplete: got {received} of {total} bytes")
    return received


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


def hf_endpoint() -> str:
    """The Hugging Face Hub URL `hf://` agents are fetched from (`$HF_ENDPOINT` or the Hub)."""
    return (os.environ.get(HF_ENDPOINT_ENV) or "https://huggingface.co").rstrip("/")


def hf_url(spec: str) -> str:
    """The Hub's download URL of `hf://<owner>/<repo>[@<revision>]/<file>`
    (`<endpoint>/<repo_id>/resolve/<revision>/<file>`, revision `main` by default)."""
    repo_id, filename, revision = parse_hf(spec)
    quoted = "/".join(urllib.parse.quote(part, safe="") for part in filename.split("/"))
    revision = urllib.parse.quote(revision or "main", safe="")
    return f"{hf_endpoint()}/{repo_id}/resolve/{revision}/{quoted}"


def hf_headers() -> dict[str, str]:
    """The request headers of a Hub download: `$HF_TOKEN` as a bearer token when set (an
    opener that follows a redirect to another host drops it, `dexdash.api.access`)."""
    token = os.environ.get(HF_TOKEN_ENV)
    return {"Authorization": f"Bearer {token}"} if token else {}


def hf_download(
    spec: str, *, cache_dir: str | os.PathLike | None = None, max_bytes: int | None = None
) -> Path:
    """The local file of `hf://<owner>/<repo>/<file>`: the copy fetched as its Hub URL when
    there is one (a server's checked download), else via `huggingface_hub.hf_hub_download`
    (`max_bytes`: refused first when the Hub says the file is larger)."""
    repo_id, filename, revision = parse_hf(spec)
    fetched = cached_path(hf_url(spec), cache_dir)
    if fetched.is_file():
        return fetched
    try:
        import huggingface_hub
    except ImportError:
        raise CheckpointError(
            spec, "hf:// agents need the huggingface_hub package (pip install huggingface_hub)"
        ) from None
    try:
        if max_bytes is not None:
            url = huggingface_hub.hf_hub_url(repo_id, filename, revision=revision)
            size = huggingface_hub.get_hf_file_metadata(url).size
            if size is not None and size > max_bytes:
                raise _too_large(spec, size, max_bytes)
        local = huggingface_hub.hf_hub_download(
            repo_id=repo_id,
            filename=filename,
            revision=revision,
            cache_dir=str(cache_root(cache_dir) / "hf"),
        )
    except CheckpointError:
        raise
    except Exception as exc:  # huggingface_hub raises many kinds (network, 404, auth, offline)
        first_line = (str(exc).strip().splitlines() or [""])[0]
        raise CheckpointError(
            spec, f"download from the Hugging Face Hub failed: {type(exc).__name__}: {first_line}"
        ) from None
    return Path(local)
