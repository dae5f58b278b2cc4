"""`/api/checkpoints`: upload a policy checkpoint (validated safely first) and list them."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status

from dexdash.api.deps import CoreDep, SettingsDep
from dexdash.api.errors import PayloadTooLarge
from dexdash.api.schemas import CheckpointPublic, CheckpointsPublic, error_responses
from dexdash.api.uploads import list_checkpoints, save_upload
from dexdash.policy.agents.ref import DEMO_ABOUT, EXPERT

router = APIRouter(prefix="/checkpoints", tags=["checkpoints"])

# Agents every server runs without an upload.
BUILTIN_AGENTS = (
    *((name, f"the bundled {about}") for name, about in DEMO_ABOUT.items()),
    (EXPERT, "the scripted expert of each task (no learning: an upper bound)"),
)


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses={
        200: {"model": CheckpointPublic, "description": "the same file was uploaded before"},
        **error_responses(
            {
                413: "larger than the server's upload limit",
                422: "not a checkpoint dexdash loads safely",
                507: "no space for it (the disk)",
            }
        ),
    },
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/octet-stream": {"schema": {"type": "string"}}},
        }
    },
)
async def upload_checkpoint(
    request: Request,
    response: Response,
    settings: SettingsDep,
    core: CoreDep,
    name: Annotated[str, Query(description="the file name, e.g. model_epoch_2000.pth")],
) -> CheckpointPublic:
    """Upload a `.pth` file as the raw request body (`curl --data-binary @model.pth
    'http://HOST:PORT/api/checkpoints?name=model.pth'`). It is opened with the safe loader
    (pickled code is refused without running) and must be a policy dexdash evaluates; then
    a job runs it with `agent` set to the returned `agent` (`upload:<id>`)."""
    core.check_takes_work("uploads are refused")
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > settings.max_upload_bytes:
        raise PayloadTooLarge(
            f"the upload ({length} bytes) is larger than this server's limit of "
            f"{settings.max_upload_bytes} bytes (DEXDASH_MAX_UPLOAD_BYTES)"
        )
    record, new = await save_upload(
        settings.checkpoints_dir, name, request.stream(), max_bytes=settings.max_upload_bytes
    )
    if not new:
        response.status_code = status.HTTP_200_OK
    return CheckpointPublic(**record.as_dict(), builtin=False, description=None)


@router.get("")
def get_checkpoints(settings: SettingsDep) -> CheckpointsPublic:
    """The agents a job can run: the built-in ones, then uploads (newest first)."""
    builtin = [
        CheckpointPublic(id=agent, name=agent, agent=agent, builtin=True, description=text)
        for agent, text in BUILTIN_AGENTS
    ]
    uploads = [
        CheckpointPublic(**r.as_dict(), builtin=False, description=None)
        for r in list_checkpoints(settings.checkpoints_dir)
    ]
    return CheckpointsPublic(data=builtin + uploads)
