"""`/api/events`: server-sent events of job and episode changes (see `dexdash.api.events`)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import StreamingResponse

from dexdash.api.deps import EventsDep, SettingsDep
from dexdash.api.events import sse_stream

router = APIRouter(tags=["events"])


@router.get(
    "/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}, "description": "the event stream"}},
)
def events(hub: EventsDep, settings: SettingsDep) -> StreamingResponse:
    """A `text/event-stream` of `job` and `episode` events (JSON data) as the store changes,
    with a heartbeat comment every `events_heartbeat_s` seconds."""
    return StreamingResponse(
        sse_stream(hub, heartbeat_s=settings.events_heartbeat_s),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
