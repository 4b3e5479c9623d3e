"""Schemathesis hooks for tests/service/reliability/test_schemathesis.py (loaded through SCHEMATHESIS_HOOKS).

- `problem_details`: every error response (status >= 400), documented or not, is an RFC 9457 problem:
  application/problem+json with `type`, `title` and `status` equal to the HTTP status.
- binary parts (image, mask, depth) are drawn from real images of one size as well as from arbitrary bytes, so some
  submissions are valid jobs and the stateful phase can follow the 202 response's links to a job that exists.
"""

from __future__ import annotations

import json
from typing import Any

import schemathesis
from hypothesis import strategies as st

from tests.service.helpers import mask_png, photo_png

W, H = 96, 80
VALID_FILES = [photo_png(W, H, seed=1), mask_png(W, H, (10, 10, 80, 70))]


@schemathesis.check
def problem_details(ctx: Any, response: schemathesis.Response, case: schemathesis.Case) -> bool | None:
    if response.status_code < 400:
        return None
    content_type = response.headers.get("content-type", [""])[0]
    if not content_type.startswith("application/problem+json"):
        raise AssertionError(f"{response.status_code} answered as {content_type!r}, not application/problem+json")
    body = json.loads(response.content)
    for key in ("type", "title", "status"):
        if key not in body:
            raise AssertionError(f"problem without {key!r}: {body}")
    if body["status"] != response.status_code:
        raise AssertionError(f"problem status {body['status']} on an HTTP {response.status_code}")
    return True


schemathesis.openapi.format("binary", st.sampled_from(VALID_FILES) | st.binary(max_size=256))
