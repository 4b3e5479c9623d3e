"""docs/DESIGN.md is in the repository, and every section of it that the code, the help texts, the OpenAPI
description and the docs cite (as "docs/DESIGN.md section 4") is a numbered heading of it."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "docs" / "DESIGN.md"
# "docs/DESIGN.md section 4", "[DESIGN.md](DESIGN.md) section 3", "DESIGN.md sections 5 and 8", across a line break.
CITATION = re.compile(r"DESIGN\.md(?:\]\([^)]*\))?\s+sections?\s+(\d+(?:(?:,\s*|\s+and\s+)\d+)*)")
# The old form, naming a document that is not in the repository.
BARE = re.compile(r"\bDESIGN\s+section")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".json", ".js", ".html", ".css", ".yaml", ".yml", ".txt", ".cfg", ".sh"}


def tracked_text_files() -> list[Path]:
    listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    paths = [ROOT / line for line in listed.splitlines()]
    named = {"Makefile", "Dockerfile.api", "Dockerfile.worker"}
    return [p for p in paths if p.is_file() and (p.suffix in TEXT_SUFFIXES or p.name in named)]


def design_sections() -> set[int]:
    return {int(m) for m in re.findall(r"^## (\d+)\. ", DESIGN.read_text(), re.M)}


def test_design_doc_has_its_numbered_sections() -> None:
    assert design_sections() == set(range(1, 9))


def test_every_cited_design_section_exists() -> None:
    sections = design_sections()
    cited: dict[int, list[str]] = {}
    for path in tracked_text_files():
        if path == DESIGN:
            continue
        text = path.read_text(errors="replace")
        assert not BARE.search(text), f"{path.relative_to(ROOT)} cites the design without naming docs/DESIGN.md"
        for match in CITATION.finditer(text):
            for number in re.findall(r"\d+", match.group(1)):
                cited.setdefault(int(number), []).append(str(path.relative_to(ROOT)))
    assert cited, "no citation found: the pattern no longer matches how the repository cites the design"
    missing = {n: files for n, files in cited.items() if n not in sections}
    assert not missing, f"cited but not a heading of docs/DESIGN.md: {missing}"
