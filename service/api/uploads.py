"""Reading the multipart body of POST /v1/extractions within the upload limit.

The limit holds whether or not the client sends Content-Length: a declared length over it is refused before a byte
is read, and a chunked body is counted as it arrives and cut off at the limit.
"""

from __future__ import annotations

from dataclasses import dataclass

from starlette.datastructures import UploadFile
from starlette.requests import Request
from starlette.types import Message, Receive

from service.api.problems import ApiProblem
from service.api.validation import Upload
from service.schemas import FieldProblem

FILE_FIELDS = ("image", "mask", "depth")
TEXT_FIELDS = ("quad", "box", "options")
MAX_TEXT_FIELD_BYTES = 64 * 1024


@dataclass
class ExtractionForm:
    image: Upload | None
    mask: Upload | None
    depth: Upload | None
    quad: str | None
    box: str | None
    options: str | None


def _too_large(limit: int) -> ApiProblem:
    return ApiProblem("too-large", f"the request body is over the {limit / 2**20:.1f} MiB upload limit")


def limited_receive(receive: Receive, limit: int) -> Receive:
    seen = 0

    async def receive_within_limit() -> Message:
        nonlocal seen
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > limit:
                raise _too_large(limit)
        return message

    return receive_within_limit


async def read_extraction_form(request: Request, limit: int) -> ExtractionForm:
    content_type = request.headers.get("content-type", "")
    if not content_type.lower().startswith("multipart/form-data"):
        raise ApiProblem(
            "malformed-request",
            f"expected a multipart/form-data body, got {content_type or 'none'!r}",
            [FieldProblem(field="Content-Type", message="must be multipart/form-data")],
        )
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise _too_large(limit)
    limited = Request(request.scope, limited_receive(request.receive, limit))
    form = await limited.form(
        max_files=len(FILE_FIELDS), max_fields=len(TEXT_FIELDS), max_part_size=MAX_TEXT_FIELD_BYTES
    )
    try:
        unknown = sorted(set(form.keys()) - set(FILE_FIELDS) - set(TEXT_FIELDS))
        if unknown:
            raise ApiProblem(
                "invalid-input",
                f"unknown field(s) {', '.join(unknown)}; the fields are {', '.join(FILE_FIELDS + TEXT_FIELDS)}",
                [FieldProblem(field=name, message="unknown field") for name in unknown],
            )
        files: dict[str, Upload | None] = {}
        for name in FILE_FIELDS:
            value = form.get(name)
            if value is None:
                files[name] = None
            elif isinstance(value, UploadFile):
                data = await value.read()
                # A form's file input left empty arrives as a part with no filename and no bytes: it was not given.
                files[name] = None if not data and not value.filename else Upload(field=name, data=data)
            else:
                raise ApiProblem.field("invalid-input", name, "must be a file part (with a filename), not text")
        texts: dict[str, str | None] = {}
        for name in TEXT_FIELDS:
            value = form.get(name)
            if isinstance(value, UploadFile):
                data = await value.read()
                try:
                    texts[name] = data.decode()
                except UnicodeDecodeError:
                    raise ApiProblem.field("malformed-request", name, "is not UTF-8 text") from None
            else:
                texts[name] = value
        return ExtractionForm(
            image=files["image"],
            mask=files["mask"],
            depth=files["depth"],
            quad=texts["quad"],
            box=texts["box"],
            options=texts["options"],
        )
    finally:
        await form.close()
