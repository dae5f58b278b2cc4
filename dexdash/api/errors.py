"""Domain errors as HTTP responses: one handler maps every `DexdashError` kind to a code.

The body is `{"detail": <the error's message>, "error": <its class name>}`; the message says
what was wrong and what is allowed. A prompt answered (or withdrawn) before this answer adds
`"prompt"`: the row as recorded, with the answer that counts. Request-shape errors
(malformed JSON, a wrong type) stay FastAPI's 422 with the field's location.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from dexdash.api.access import AccessRefused
from dexdash.api.blinding import HiddenByDuel
from dexdash.api.resolver import ResolveTimeout
from dexdash.api.uploads import UploadTooLarge
from dexdash.errors import CheckpointError, DatasetError, DexdashError, SpecError, UnknownNameError
from dexdash.io.disk import DiskFullError, free_mb, is_disk_full
from dexdash.jobs import PromptClosed, StateError, StoreError
from dexdash.robot.errors import RobotConnectionError, RobotError

__all__ = [
    "ArtifactNameError",
    "AsciiJSONResponse",
    "PayloadTooLarge",
    "UnknownArtifactError",
    "ViewerDisabled",
    "http_status",
    "install_error_handlers",
]


class ArtifactNameError(DexdashError, ValueError):
    """An artifact name that would leave its job's folder."""


class UnknownArtifactError(DexdashError, LookupError):
    """A job has no file of that name."""


class PayloadTooLarge(DexdashError):
    """A request body larger than the server takes."""


class ViewerDisabled(DexdashError):
    """The server runs without the live viewer."""


# Most specific first: the first class the error is an instance of decides.
_STATUS: tuple[tuple[type[Exception], int], ...] = (
    (UnknownArtifactError, 404),
    (ArtifactNameError, 400),
    (AccessRefused, 403),
    (HiddenByDuel, 403),  # a blind duel's job, while the duel runs
    (ResolveTimeout, 504),
    (DiskFullError, 507),  # no space: new work waits until there is
    (PayloadTooLarge, 413),
    (UploadTooLarge, 413),
    (PromptClosed, 409),
    (ViewerDisabled, 409),
    (RobotConnectionError, 502),  # the robot agent of a job does not answer
    (RobotError, 409),  # it refused (busy, e-stopped)
    # The store's unknown job, episode, prompt, sweep or duel (`KeyError`s, before `StoreError`),
    # and an episode the viewer was asked to show and has not got.
    (LookupError, 404),
    (StateError, 409),
    (StoreError, 503),
    (UnknownNameError, 422),
    (SpecError, 422),
    (CheckpointError, 422),
    (DatasetError, 422),
    (DexdashError, 400),
)


class AsciiJSONResponse(JSONResponse):
    """JSON with every non-ASCII character escaped: a client's text that is not valid
    Unicode (a lone surrogate escape such as backslash-ud800) comes back escaped instead of
    failing to encode."""

    def render(self, content: Any) -> bytes:
        return json.dumps(content, separators=(",", ":"), allow_nan=False).encode("ascii")


def http_status(exc: DexdashError) -> int:
    """The HTTP status code of a domain error."""
    for kind, status in _STATUS:
        if isinstance(exc, kind):
            return status
    return 500  # pragma: no cover - DexdashError is the last entry


async def _dexdash_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, DexdashError)
    content: dict[str, Any] = {"detail": str(exc), "error": type(exc).__name__}
    if isinstance(exc, PromptClosed):  # the second answer is told what was recorded
        content["prompt"] = asdict(exc.prompt)
    return AsciiJSONResponse(status_code=http_status(exc), content=content)


def _json_safe(value: Any) -> Any:
    """`value` with every number JSON cannot carry (NaN, an infinity: Python's JSON reader
    takes `NaN`, `Infinity` and `1e400`) spelt as text, so that a 422 can echo it."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_json_safe(item) for item in value]
    return value


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    """FastAPI's 422 for a malformed request, encoded safely (see AsciiJSONResponse)."""
    assert isinstance(exc, RequestValidationError)
    detail = _json_safe(jsonable_encoder(exc.errors()))
    return AsciiJSONResponse(status_code=422, content={"detail": detail})


async def _os_error(request: Request, exc: Exception) -> JSONResponse:
    """An `OSError` that reached a route (a file the server writes): a full disk is a 507
    that says so; anything else a 500 without the server's details."""
    assert isinstance(exc, OSError)
    if is_disk_full(exc):
        runs_dir = request.app.state.settings.runs_dir
        detail = (
            f"no space left on the server's disk ({free_mb(runs_dir):.0f} MB free in its "
            f"runs directory): {exc.strerror or exc}; try again once space is freed"
        )
        return AsciiJSONResponse(status_code=507, content={"detail": detail, "error": "DiskFull"})
    return AsciiJSONResponse(
        status_code=500,
        content={"detail": f"the server could not read or write a file: {exc.strerror or exc}",
                 "error": "OSError"},
    )  # fmt: skip


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(DexdashError, _dexdash_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(OSError, _os_error)
