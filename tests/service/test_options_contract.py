"""One extraction contract: `mate extract` and the HTTP API accept and refuse the same option values, name the same
field, and GET /v1/options serves the contract the page reads. Real HTTP against the deployment, the real CLI."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import httpx
import pytest
from click.testing import CliRunner

from mate_engine import options as contract
from mate_engine.cli import engine as mate
from mate_engine.cli.common import flag_of
from tests.service.conftest import AUTH_A, Deployment, wait_status
from tests.service.helpers import multipart, photo_png

pytestmark = [pytest.mark.integration, pytest.mark.slow]

W, H = 64, 48
PHOTO = photo_png(W, H)
CLASSICAL = {"engine": "classical"}  # accepted values run on the classical engine: a real job in seconds
DIFFUSION = {"engine": "diffusion", "size": 32, "steps": 1}

# (options, accepted?, the contract field a refusal names); every row runs through both front ends.
TABLE: list[tuple[dict[str, Any], bool, str | None]] = [
    ({**CLASSICAL, "size": 16}, True, None),
    ({**CLASSICAL, "size": 48}, True, None),  # a multiple of 16, not of 32 (the API's old rule)
    ({**CLASSICAL, "size": 32, "tileable": False}, True, None),
    ({**CLASSICAL, "size": 32, "fill_highlights": False}, True, None),
    ({**CLASSICAL, "size": 32, "steps": 1000}, True, None),
    ({**CLASSICAL, "size": 32, "seed": contract.SEED_MAX}, True, None),
    ({**CLASSICAL, "size": 32, "guidance": 0.0}, True, None),  # the CLI's range, 0 to 30 (the API had 1 to 20)
    ({**CLASSICAL, "size": 32, "guidance": 30}, True, None),
    ({**CLASSICAL, "size": 32, "scheduler": "pndm"}, True, None),  # the eighth scheduler the CLI help left out
    ({**CLASSICAL, "size": 32, "normal_convention": "directx"}, True, None),
    ({**DIFFUSION, "scheduler": "euler_a", "guidance": 1.5}, True, None),
    ({**CLASSICAL, "size": 32, "fov": 70}, True, None),  # the camera's field of view, as `mate rectify --fov`
    ({**CLASSICAL, "size": 32, "fov": "auto"}, True, None),
    ({"size": 0}, False, "size"),
    ({"size": 8}, False, "size"),
    ({"size": 24}, False, "size"),
    ({"size": 100}, False, "size"),
    ({"size": -16}, False, "size"),
    ({"size": contract.SIZE_MAX + 16}, False, "size"),
    ({"steps": 0}, False, "steps"),
    ({"steps": contract.STEPS_MAX + 1}, False, "steps"),
    ({"seed": -1}, False, "seed"),
    ({"seed": contract.SEED_MAX + 1}, False, "seed"),
    ({"guidance": -0.5}, False, "guidance"),
    ({"guidance": 30.5}, False, "guidance"),
    ({"scheduler": "magic"}, False, "scheduler"),
    ({"engine": "magic"}, False, "engine"),
    ({"normal_convention": "vulkan"}, False, "normal_convention"),
    ({"fov": 170}, False, "fov"),
    ({"fov": 4.5}, False, "fov"),
]


def cli_args(options: dict[str, Any]) -> list[str]:
    args: list[str] = []
    for name, value in options.items():
        if name == "tileable":
            args.append("--tileable" if value else "--no-tileable")
        elif name == "fill_highlights":
            args.append("--fill-highlights" if value else "--keep-highlights")
        else:
            args += [flag_of(name), str(value)]
    return args


def run_cli(options: dict[str, Any], folder: Path, checkpoint: Path) -> tuple[int, str, Path]:
    photo = folder / "photo.png"
    photo.write_bytes(PHOTO)
    out = folder / "material.zip"
    argv = ["extract", str(photo), "-o", str(out), "--rectify", "none", "--checkpoint", str(checkpoint),
            "--device", "cpu", *cli_args(options)]  # fmt: skip
    result = CliRunner().invoke(mate, argv)
    return result.exit_code, result.stderr if hasattr(result, "stderr") else result.output, out


def run_api(client: httpx.Client, options: dict[str, Any]) -> httpx.Response:
    files, data = multipart(PHOTO, options={**options, "rectify": "none"})
    return client.post("/v1/extractions", files=files, data=data, headers=AUTH_A)


@pytest.mark.parametrize(("options", "accepted", "field"), TABLE, ids=[json.dumps(row[0]) for row in TABLE])
def test_cli_and_api_accept_and_refuse_alike(
    deployment: Deployment,
    client: httpx.Client,
    tiny_checkpoint: Path,
    tmp_path: Path,
    options: dict[str, Any],
    accepted: bool,
    field: str | None,
) -> None:
    code, err, out = run_cli(options, tmp_path, tiny_checkpoint)
    response = run_api(client, options)
    if accepted:
        assert code == 0, err
        assert response.status_code == 202, response.text
        job = wait_status(client, response.json()["id"], AUTH_A, {"succeeded", "failed", "canceled"})
        assert job["status"] == "succeeded", job
        size = options.get("size", contract.DEFAULTS["size"])
        with zipfile.ZipFile(out) as zf:
            cli_material = json.loads(zf.read("material.json"))
        api_material = job["result"]["material"]
        for material in (cli_material, api_material):
            assert material["size"] == [size, size]
            assert material["tileable"] is options.get("tileable", True)
            assert material["engine"]["highlights"]["fill"] is options.get("fill_highlights", True)
            assert material["model"]["name"] == ("classical" if options["engine"] == "classical" else "random-tiny")
            assert material["source"]["image_sha256"] == hashlib.sha256(PHOTO).hexdigest()  # the file's bytes
            # the camera the region was read through: the field of view given, else (a PNG has no EXIF) the default
            given = options.get("fov", "auto") != "auto"
            camera = {"fov_deg": float(options["fov"]) if given else contract.FOV_FALLBACK_DEG,
                      "source": "given" if given else "default"}  # fmt: skip
            assert material["engine"]["rectify"]["camera"] == camera
        return
    assert field is not None
    assert code == 2, err
    assert flag_of(field) in err  # the CLI words the contract's field as its flag
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith(f"error: {flag_of(field)}: "), err
    assert not out.exists()
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    assert [e["field"] for e in response.json()["errors"]] == [f"options.{field}"]


def test_the_same_refusal_reads_the_same(deployment: Deployment, client: httpx.Client, tmp_path: Path) -> None:
    """The engine's message, worded only by how each front end names the field."""
    code, err, _ = run_cli({"size": 100}, tmp_path, tmp_path / "no-checkpoint-needed")
    problem = run_api(client, {"size": 100}).json()["errors"][0]
    assert code == 2 and err.strip() == f"error: --size: {problem['message']}"
    assert "multiple of 16 from 16 to 4096" in problem["message"]


def test_options_endpoint_serves_the_contract(client: httpx.Client) -> None:
    served = client.get("/v1/options", headers=AUTH_A).json()["options"]
    assert served["engine"]["choices"] == list(contract.ENGINES)
    assert served["scheduler"]["choices"] == list(contract.SCHEDULERS)
    assert served["size"]["multiple_of"] == contract.SIZE_MULTIPLE and served["size"]["minimum"] == contract.SIZE_MIN
    assert served["size"]["maximum"] == 2048  # MATE_MAX_SIZE's default caps the contract's 4096
    assert served["steps"]["maximum"] == 1000  # the deployment sets MATE_MAX_STEPS=1000
    assert (served["guidance"]["minimum"], served["guidance"]["maximum"]) == (0.0, 30.0)
    fov = served["fov"]
    assert (fov["default"], fov["exclusive_minimum"], fov["exclusive_maximum"]) == ("auto", 5.0, 170.0)
    assert served["size"]["default"] == 512 and served["steps"]["default"] == 20
    assert client.get("/v1/options").status_code == 401  # a /v1 route like the others


def test_classical_job_is_seamless_at_its_size(client: httpx.Client) -> None:
    response = run_api(client, {"engine": "classical", "size": 64})
    assert response.status_code == 202, response.text
    job = wait_status(client, response.json()["id"], AUTH_A, {"succeeded", "failed"})
    assert job["status"] == "succeeded", job
    data = client.get(f"/v1/extractions/{job['id']}/result", headers=AUTH_A).content
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        material = json.loads(zf.read("material.json"))
    assert material["size"] == [64, 64] and material["tileable"] is True
    assert material["model"]["name"] == "classical"
