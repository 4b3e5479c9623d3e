"""Settings from the environment, and the deployment files under docker/."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from pydantic import ValidationError

from service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]


def test_settings_read_comma_lists_and_blank_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MATE_API_KEYS", " k1, k2,,")
    monkeypatch.setenv("MATE_CORS_ORIGINS", "http://a.test")
    monkeypatch.setenv("MATE_CHECKPOINT", "")
    monkeypatch.setenv("MATE_BROKER_URL", "redis://r:6379/0")
    settings = Settings()
    assert settings.api_keys == ["k1", "k2"]
    assert settings.cors_origins == ["http://a.test"]
    assert settings.checkpoint is None
    assert not settings.embedded
    monkeypatch.setenv("MATE_BROKER_URL", "")
    assert Settings().embedded


def test_time_limit_must_stay_below_the_visibility_timeout() -> None:
    with pytest.raises(ValidationError, match="VISIBILITY"):
        Settings(job_time_limit_s=3600, visibility_timeout_s=3600)
    settings = Settings(job_time_limit_s=600, visibility_timeout_s=3600)
    assert settings.soft_time_limit_s < settings.job_time_limit_s


def test_celery_is_configured_for_long_jobs() -> None:
    from service.worker.celery_config import celery_config

    settings = Settings(broker_url="redis://r:6379/0", job_time_limit_s=900, visibility_timeout_s=3600)
    conf = celery_config(settings)
    assert conf["task_acks_late"] and conf["task_reject_on_worker_lost"]
    assert conf["worker_prefetch_multiplier"] == 1 and conf["worker_pool"] == "prefork"
    assert conf["task_time_limit"] == 900 < conf["broker_transport_options"]["visibility_timeout"]
    assert conf["task_soft_time_limit"] < conf["task_time_limit"]
    assert conf["task_routes"]["mate.train"]["queue"] == "training"
    assert conf["result_backend"] is None


def test_gateway_imports_stay_light() -> None:
    """What the API image has: no torch, no OpenCV, no diffusers (it installs the package without them)."""
    code = (
        "import sys, service.cli, service.api.app\n"
        "service.api.app.create_app()\n"
        "heavy = [m for m in ('torch', 'cv2', 'diffusers', 'transformers', 'scipy') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def compose() -> dict:
    return yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())


def test_compose_file_describes_the_deployment() -> None:
    spec = compose()
    services = spec["services"]
    assert set(services) == {"redis", "api", "worker", "trainer"}
    assert "--appendonly" in services["redis"]["command"] and "yes" in services["redis"]["command"]
    assert services["api"]["command"][:2] == ["mate", "api"]
    assert services["api"]["build"]["dockerfile"] == "docker/Dockerfile.api"
    assert services["worker"]["command"][:2] == ["mate", "worker"]
    assert "replicas" in services["worker"]["deploy"]
    assert services["trainer"]["command"][:2] == ["mate", "trainer"]
    for name in ("api", "worker"):
        assert services[name]["environment"]["MATE_BROKER_URL"] == "redis://redis:6379/0"
        assert "artifacts:/data/artifacts" in services[name]["volumes"]
    assert any(v.startswith("models:") for v in services["worker"]["volumes"])
    assert {"redis-data", "artifacts", "models"} <= set(spec["volumes"])
    for dockerfile in ("Dockerfile.api", "Dockerfile.worker"):
        assert (ROOT / "docker" / dockerfile).is_file()
    api = (ROOT / "docker" / "Dockerfile.api").read_text()
    assert "--no-deps" in api and "torch==" not in api
    assert "TORCH_VARIANT" in (ROOT / "docker" / "Dockerfile.worker").read_text()


def test_the_images_install_extras_that_exist() -> None:
    """The worker image's `pip install ".[...]"` names only extras of pyproject.toml (a renamed one would fail)."""
    import re
    import tomllib

    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    worker = (ROOT / "docker" / "Dockerfile.worker").read_text()
    named = re.findall(r"\.\[([a-z,-]+)\]", worker)
    assert named, "the worker image installs the package with its extras"
    for group in named:
        assert set(group.split(",")) <= extras, group
    assert "service" in named[0] and "dev" not in named[0]
    # The gateway image reads the `service` extra by name from pyproject.toml.
    assert '["optional-dependencies"]["service"]' in (ROOT / "docker" / "Dockerfile.api").read_text()


def _compose_command() -> list[str] | None:
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True).returncode == 0:
        return [docker, "compose"]
    legacy = shutil.which("docker-compose")
    return [legacy] if legacy else None


def test_compose_config_resolves() -> None:
    """`docker compose config` where a compose client exists; else the same interpolation checks by hand."""
    command = _compose_command()
    files = [ROOT / "docker" / "compose.yaml", ROOT / "docker" / "compose.gpu.yaml"]
    if command is not None:
        for extra in ([], ["-f", str(files[1])]):
            result = subprocess.run(
                [*command, "-f", str(files[0]), *extra, "config", "--quiet"], capture_output=True, text=True
            )
            assert result.returncode == 0, result.stderr
        return
    # No compose client: every ${VAR:-default} must have a default, and the GPU overlay must name real services.
    import re

    text = files[0].read_text()
    for match in re.finditer(r"\$\{([A-Z_]+)([^}]*)\}", text):
        assert match.group(2).startswith(":-"), f"{match.group(0)} has no default"
    overlay = yaml.safe_load(files[1].read_text())
    assert set(overlay["services"]) <= set(compose()["services"])
