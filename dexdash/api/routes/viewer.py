"""`/api/viewer`: where the live 3D viewer is, what it shows, and choosing what it shows.

The viewer (`dexdash.viz.Viewer`, a viser server started by the lifespan) has its own port.
`url` is as the server sees it; a browser on another machine reaches the same `port` on the
host it loaded the dashboard from. `show` sets what the browsers that follow the dashboard
show (a browser that picked an episode in the viewer's own dropdown keeps its choice).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request

from dexdash.api.deps import SettingsDep, TrustedDep
from dexdash.api.errors import ViewerDisabled
from dexdash.api.redact import redact
from dexdash.api.schemas import ErrorPublic, ViewerPublic, ViewerShow, ViewerTargetPublic

router = APIRouter(prefix="/viewer", tags=["viewer"])


def _viewer(request: Request) -> Any:
    viewer = request.state.core.viewer
    if viewer is None:
        raise ViewerDisabled(
            "this server runs without the live viewer (started with --no_viewer); "
            "restart it without that flag"
        )
    return viewer


def _target(target: Any) -> ViewerTargetPublic | None:
    if target is None:
        return None
    return ViewerTargetPublic(
        kind=target.kind, job_id=target.key.job_id, episode_index=target.key.episode_index
    )


@router.get("")
def get_viewer(request: Request, trusted: TrustedDep, settings: SettingsDep) -> ViewerPublic:
    """The viewer's URL and port, how many browsers watch, the running episodes it has
    frames of, and what browsers following the dashboard show (`null`: the newest); a duel
    that runs blind at a robot has its episodes left out.
    `loopback_only`: it listens on the server's loopback alone (a private server)."""
    viewer = request.state.core.viewer
    if viewer is None:
        return ViewerPublic(enabled=False)
    status = viewer.status()
    blind = request.state.core.store.duels.blind()  # a blind duel's episodes are not named
    showing = status.default if status.default and status.default.key.job_id not in blind else None
    return ViewerPublic(
        enabled=True,
        loopback_only=settings.private,
        url=status.url,
        port=viewer.port,
        clients=status.clients,
        running=[
            {
                "job_id": e.job_id,
                "episode_index": e.episode_index,
                "worker": e.worker if trusted else redact(e.worker),
                "task": e.task,
                "step": e.step,
                "return": e.return_,
                "success": e.success,
            }
            for e in status.running
            if e.job_id not in blind
        ],
        showing=_target(showing),
        frames_received=status.frames_received,
    )


@router.post(
    "/show",
    responses={
        404: {"model": ErrorPublic, "description": "the episode neither runs nor is recorded"},
        409: {"model": ErrorPublic, "description": "the server runs without the viewer"},
    },
)
def show(body: ViewerShow, request: Request) -> ViewerTargetPublic:
    """Show a job's episode: live while it runs, its replay once it has finished."""
    target = _target(_viewer(request).show(body.job_id, body.episode_index))
    assert target is not None  # show() raises when there is no such episode
    return target


@router.post("/follow", responses={409: {"model": ErrorPublic}})
def follow(request: Request, settings: SettingsDep) -> ViewerPublic:
    """Go back to following the newest running episode."""
    _viewer(request).follow_live()
    return get_viewer(request, trusted=True, settings=settings)  # a change: with the token
