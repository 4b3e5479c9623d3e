"""GET /v1/limits: the upload limits of this deployment, so a client (the web page) can downsize a photo that is
over them before it uploads, rather than have it refused."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.deps import Owner, State
from service.api.problems import responses
from service.schemas import UploadLimits

router = APIRouter(prefix="/v1/limits", tags=["extractions"])


@router.get(
    "",
    response_model=UploadLimits,
    summary="The largest upload this service takes",
    description="The pixel count an image may have (MATE_MAX_PIXELS; larger ones are refused with 413) and the "
    "largest multipart body (MATE_MAX_UPLOAD_BYTES).",
    responses=responses(401),
)
def get_limits(state: State, owner: Owner) -> UploadLimits:
    settings = state.settings
    return UploadLimits(max_pixels=settings.max_pixels, max_upload_bytes=settings.max_upload_bytes)
