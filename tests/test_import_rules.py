"""The import rules of docs/DESIGN.md section 1, checked on every run."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_linter_contracts_hold() -> None:
    lint_imports = Path(sys.executable).parent / "lint-imports"
    result = subprocess.run([str(lint_imports)], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_engine_cli_does_not_load_torch_for_help() -> None:
    code = "import sys, service.cli; assert 'torch' not in sys.modules, 'torch loaded by the CLI group'"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_engine_never_imports_service_stack() -> None:
    code = (
        "import sys, pkgutil, importlib, mate_engine\n"
        "for m in pkgutil.walk_packages(mate_engine.__path__, 'mate_engine.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = [n for n in ('fastapi', 'celery', 'redis', 'pydantic_settings', 'service') if n in sys.modules]\n"
        "assert not bad, bad\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_the_classical_engine_does_not_load_the_model_stack(tmp_path: Path) -> None:
    # `mate extract --engine classical` needs no model: diffusers alone is seconds of its start-up
    code = (
        "import sys\n"
        "from click.testing import CliRunner\n"
        "from service.cli import main\n"
        "args = ['extract', 'mate_engine/examples/tilted_tiles.png', '-o', sys.argv[1], '--engine', 'classical',\n"
        "        '--size', '64']\n"
        "result = CliRunner().invoke(main, args)\n"
        "assert result.exit_code == 0, result.output\n"
        "bad = [n for n in ('diffusers', 'transformers', 'mate_engine.pipeline') if n in sys.modules]\n"
        "assert not bad, bad\n"
    )
    out = tmp_path / "classical.zip"
    result = subprocess.run([sys.executable, "-c", code, str(out)], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert out.is_file()
