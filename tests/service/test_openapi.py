"""The committed spec is the app's spec, and it documents every error as a problem."""

from __future__ import annotations

import json
from pathlib import Path

from service.api.export_openapi import render

SPEC = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"


def test_committed_spec_matches_the_app() -> None:
    assert SPEC.read_text() == render(), "openapi/openapi.json is stale: run `make openapi` and commit it"


def test_every_route_of_the_contract_is_in_the_spec_with_its_errors() -> None:
    paths = json.loads(SPEC.read_text())["paths"]
    expected = {
        ("post", "/v1/extractions"): {"202", "400", "401", "413", "415", "422", "429"},
        ("get", "/v1/extractions/{job_id}"): {"200", "401", "404"},
        ("get", "/v1/extractions/{job_id}/result"): {"200", "404", "409", "410"},
        ("get", "/v1/extractions/{job_id}/maps/{name}.png"): {"200", "404", "409", "410"},
        ("get", "/v1/extractions/{job_id}/events"): {"200", "404"},
        ("delete", "/v1/extractions/{job_id}"): {"202", "204", "404"},
        ("get", "/livez"): {"200"},
        ("get", "/readyz"): {"200", "503"},
        ("get", "/metrics"): {"200"},
    }
    for (method, path), statuses in expected.items():
        responses = paths[path][method]["responses"]
        assert statuses <= set(responses), (method, path, sorted(responses))
        for status, response in responses.items():
            if int(status) >= 400:
                assert list(response["content"]) == ["application/problem+json"], (method, path, status)
    body = paths["/v1/extractions"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert body["required"] == ["image"]
    assert {"image", "mask", "depth", "quad", "box", "options"} == set(body["properties"])
