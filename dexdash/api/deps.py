"""Typed dependencies of the routes: the store, settings, pool and event hub of the running
app (its `ServerCore`, opened by its lifespan), and the token check."""

from __future__ import annotations

import secrets
import urllib.parse
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from dexdash.api.core import ServerCore
from dexdash.api.events import EventHub
from dexdash.api.resolver import Resolver
from dexdash.api.settings import Settings
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import WorkerPool

__all__ = [
    "TOKEN_COOKIE",
    "CoreDep",
    "EventsDep",
    "PoolDep",
    "ResolverDep",
    "SettingsDep",
    "StoreDep",
    "TrustedDep",
    "get_core",
    "get_events",
    "get_pool",
    "get_resolver",
    "get_settings",
    "get_store",
    "is_trusted",
    "require_token",
]

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_core(request: Request) -> ServerCore:
    return request.state.core


def get_store(request: Request) -> Store:
    return get_core(request).store


def get_pool(request: Request) -> WorkerPool:
    return get_core(request).pool


def get_events(request: Request) -> EventHub:
    return get_core(request).events


def get_resolver(request: Request) -> Resolver:
    return get_core(request).resolver


SettingsDep = Annotated[Settings, Depends(get_settings)]
CoreDep = Annotated[ServerCore, Depends(get_core)]
StoreDep = Annotated[Store, Depends(get_store)]
PoolDep = Annotated[WorkerPool, Depends(get_pool)]
EventsDep = Annotated[EventHub, Depends(get_events)]
ResolverDep = Annotated[Resolver, Depends(get_resolver)]

_bearer = HTTPBearer(
    auto_error=False,
    description="With DEXDASH_TOKEN set, every mutating request needs this token.",
)


# The page keeps the token in this cookie too, for what a browser fetches without the
# page's headers (the event stream, videos, file links). It vouches for reads only: a change
# needs the header, so another site's form cannot make one (cross-site request forgery).
TOKEN_COOKIE = "dexdash_token"


def _has_token(settings: Settings, request: Request, header: str | None) -> bool:
    """Whether no token is configured, or the request carries it: in its `Authorization`
    header, or (for a read) in the page's cookie."""
    if settings.token is None:
        return True
    given = header
    if given is None and request.method in SAFE_METHODS and TOKEN_COOKIE in request.cookies:
        given = urllib.parse.unquote(request.cookies[TOKEN_COOKIE])  # the page encodes it
    if given is None:
        return False
    expected = settings.token.get_secret_value().encode()
    return secrets.compare_digest(given.encode(), expected)


def _bearer_token(credentials: HTTPAuthorizationCredentials | None) -> str | None:
    return None if credentials is None else credentials.credentials


def is_trusted(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> bool:
    """Whether the reader may see the server's details (paths, tracebacks, PIDs, host
    names): always without a token configured, else with it (`dexdash.api.redact`)."""
    return _has_token(settings, request, _bearer_token(credentials))


TrustedDep = Annotated[bool, Depends(is_trusted)]


def require_token(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """With a token configured, refuse a mutating request (not GET, HEAD or OPTIONS) that
    does not carry `Authorization: Bearer <token>` (401); on a private server, any request
    under `/api` without the token (the page's own files carry no data and load, so that it
    can ask for the token)."""
    if _has_token(settings, request, _bearer_token(credentials)):
        return
    if request.method not in SAFE_METHODS:
        detail = (
            "this server needs 'Authorization: Bearer <token>' (the DEXDASH_TOKEN it was "
            "started with) on every request that changes something"
        )
    elif settings.private and request.url.path.startswith("/api/"):
        detail = (
            "this server is private (--private): every request needs 'Authorization: "
            "Bearer <token>' (the DEXDASH_TOKEN it was started with)"
        )
    else:
        return
    raise HTTPException(
        status_code=status.HTTP_401_UNAUTHORIZED,
        detail=detail,
        headers={"WWW-Authenticate": "Bearer"},
    )
