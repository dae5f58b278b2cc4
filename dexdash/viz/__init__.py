"""The live 3D viewer: workers publish body poses, a viser server shows them and replays.

Worker side (light: no viser import): `EpisodeFeed(viewer.channel_address, worker=name)`,
`feed.watch(env)`, and `with feed.episode(env, job_id=..., episode_index=...):` around
each episode. Server side: `Viewer(port=..., runs_dir=...).start()`, `viewer.url`,
`viewer.show(...)`, `viewer.follow_live()`, `viewer.status()`, `viewer.stop()`.

The server-side names load viser and mjviser (about a second) on first use, so that a
worker importing `dexdash.viz` for its feed does not pay for them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dexdash._lazy import lazy_exports
from dexdash.viz.channel import (
    DEFAULT_MAX_HZ,
    EpisodeKey,
    FrameError,
    FrameMeta,
    PoseFrame,
    PosePublisher,
    PoseReceiver,
)
from dexdash.viz.feed import EpisodeFeed

if TYPE_CHECKING:
    from dexdash.viz.view import Target
    from dexdash.viz.viewer import (
        DEFAULT_VISER_PORT,
        EpisodeNotFoundError,
        LiveEpisodeInfo,
        Viewer,
        ViewerStatus,
    )

_SERVER_SIDE = {
    "DEFAULT_VISER_PORT": "dexdash.viz.viewer",
    "EpisodeNotFoundError": "dexdash.viz.viewer",
    "LiveEpisodeInfo": "dexdash.viz.viewer",
    "Viewer": "dexdash.viz.viewer",
    "ViewerStatus": "dexdash.viz.viewer",
    "Target": "dexdash.viz.view",
}

__all__ = [
    "DEFAULT_MAX_HZ",
    "DEFAULT_VISER_PORT",
    "EpisodeFeed",
    "EpisodeKey",
    "EpisodeNotFoundError",
    "FrameError",
    "FrameMeta",
    "LiveEpisodeInfo",
    "PoseFrame",
    "PosePublisher",
    "PoseReceiver",
    "Target",
    "Viewer",
    "ViewerStatus",
]

__getattr__, __dir__ = lazy_exports(__name__, _SERVER_SIDE)
