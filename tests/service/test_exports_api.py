"""The export options over HTTP (normal_bits, normal_strength, height_scale), the upload limits the web page reads,
and the worker's bridge carrying the export options into the zip; in process (no Redis, no worker process)."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from mate_engine.maps import decode_image
from service.api.app import create_app
from service.schemas import ExtractionSpec, ResolvedOptions
from service.settings import Settings
from service.worker import engine
from tests.service.helpers import multipart, photo_png

KEY = {"Authorization": "Bearer export-key"}


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(  # type: ignore[call-arg]
        _env_file=None, artifact_dir=tmp_path / "artifacts", api_keys=["export-key"], max_pixels=50_000
    )
    with TestClient(create_app(settings)) as test_client:
        yield test_client


def test_limits_are_the_settings_and_need_the_key(client: TestClient) -> None:
    assert client.get("/v1/limits").status_code == 401
    response = client.get("/v1/limits", headers=KEY)
    assert response.status_code == 200
    assert response.json() == {"max_pixels": 50_000, "max_upload_bytes": 32 * 1024 * 1024}


def test_the_options_contract_lists_the_export_options(client: TestClient) -> None:
    rules = client.get("/v1/options", headers=KEY).json()["options"]
    assert rules["normal_bits"]["choices"] == [8, 16] and rules["normal_bits"]["default"] == 8
    assert (rules["normal_strength"]["minimum"], rules["normal_strength"]["maximum"]) == (0.0, 10.0)
    assert rules["height_scale"]["default"] == 0.02


@pytest.mark.parametrize(
    ("options", "field"),
    [({"normal_bits": 12}, "options.normal_bits"), ({"normal_bits": "16"}, "options.normal_bits"),
     ({"normal_strength": -0.5}, "options.normal_strength"), ({"normal_strength": 11}, "options.normal_strength"),
     ({"height_scale": 1.5}, "options.height_scale"), ({"height_scale": "deep"}, "options.height_scale")],
)  # fmt: skip
def test_export_options_out_of_range_are_problems_naming_the_field(
    client: TestClient, options: dict, field: str
) -> None:
    files, data = multipart(photo_png(96, 80), options=options)
    response = client.post("/v1/extractions", files=files, data=data, headers=KEY)
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    assert [e["field"] for e in response.json()["errors"]] == [field]


def test_export_options_in_range_are_accepted_and_echoed(client: TestClient) -> None:
    options = {"size": 64, "steps": 1, "normal_bits": 16, "normal_strength": 2, "height_scale": 0.1}
    files, data = multipart(photo_png(96, 80), options=options)
    response = client.post("/v1/extractions", files=files, data=data, headers=KEY)
    assert response.status_code == 202, response.text
    echoed = response.json()["options"]
    assert (echoed["normal_bits"], echoed["normal_strength"], echoed["height_scale"]) == (16, 2.0, 0.1)
    client.delete(f"/v1/extractions/{response.json()['id']}", headers=KEY)


def test_the_worker_writes_the_export_options_into_the_zip(tmp_path: Path) -> None:
    from mate_engine.checkpoint import save_random_checkpoint

    checkpoint = save_random_checkpoint(tmp_path / "ck", preset="tiny")
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    (inputs / "image.png").write_bytes(photo_png(96, 80))
    options = ResolvedOptions(size=32, steps=1, normal_bits=16, normal_strength=0.5, height_scale=0.08)
    # A quad: the worker needs no depth estimate, so no depth network is loaded.
    spec = ExtractionSpec(
        image="image.png", image_sha256="0" * 64, quad=[8, 8, 88, 10, 86, 72, 10, 70], options=options
    )
    settings = Settings(_env_file=None, checkpoint=checkpoint, device="cpu", depth_model=Path("none"))  # type: ignore[call-arg]
    out = tmp_path / "result.zip"
    material = engine.extract(settings, inputs, spec, out, lambda stage, step, total: None, lambda: False)
    assert (material["normal_bits"], material["normal_strength"], material["height_scale"]) == (16, 0.5, 0.08)
    with zipfile.ZipFile(out) as zf:
        assert decode_image(zf.read("normal.png")).dtype == np.uint16  # (Pillow would read 16-bit RGB as 8-bit)
        assert {"ao.png", "orm.png", "metallic_roughness.png"} <= set(zf.namelist())
        gltf = json.loads(zf.read("material.gltf"))
    assert gltf["materials"][0]["normalTexture"]["scale"] == 0.5
