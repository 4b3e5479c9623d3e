"""The install: serving needs the engine and the service only; each optional dependency has its own extra."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def names(requirements: list[str]) -> set[str]:
    return {re.match(r"[A-Za-z0-9_.-]+", r).group(0).lower() for r in requirements}  # type: ignore[union-attr]


def test_transformers_is_only_in_its_own_extra_and_nothing_unused_is_declared() -> None:
    extras = PROJECT["optional-dependencies"]
    assert "transformers" not in names(PROJECT["dependencies"])
    assert names(extras["depth-anything"]) == {"transformers"}
    everything = names(PROJECT["dependencies"]).union(*(names(v) for v in extras.values()))
    assert "accelerate" not in everything  # declared once and never imported


def test_the_product_path_runs_without_transformers() -> None:
    """Only a Depth Anything folder needs it (imported lazily), so the core install loads the shipped pipeline and
    the built-in depth network. Here transformers is installed (the test extra), so it is hidden from the child."""
    code = (
        "import sys\n"
        "sys.modules['transformers'] = None  # as if not installed: import fails, find_spec says absent\n"
        "import mate_engine.cli, service.cli, service.worker.engine\n"
        "from mate_engine.pipeline import ExtractionPipeline\n"
        "pipe = ExtractionPipeline.load(None, depth_model='builtin')\n"
        "assert pipe.depth_provider is not None\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_serving_installs_the_engine_and_the_service_only() -> None:
    makefile = (ROOT / "Makefile").read_text()
    serve_install = re.search(r"^\$\(SERVE_STAMP\):.*\n((?:\t.*\n)+)", makefile, re.M)
    assert serve_install is not None
    assert "-e '.[service]'" in serve_install.group(1)
    test_install = re.search(r"^\$\(TEST_STAMP\):.*\n((?:\t.*\n)+)", makefile, re.M)
    assert test_install is not None and "dev" in test_install.group(1)
    assert re.search(r"^serve: \$\(SERVE_STAMP\)$", makefile, re.M)
    for extras in re.findall(r"\.\[([a-z,-]+)\]", makefile):
        assert set(extras.split(",")) <= set(PROJECT["optional-dependencies"]), extras


def test_the_makefile_offers_the_torch_builds_of_the_worker_image() -> None:
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^TORCH \?= cpu$", makefile, re.M)
    assert "ifeq ($(TORCH),cuda)" in makefile
    dry = subprocess.run(["make", "-n", "serve", "TORCH=rocm"], cwd=ROOT, capture_output=True, text=True)
    assert dry.returncode != 0 and "TORCH must be cpu or cuda" in dry.stderr
