"""The repository stands alone: a licence file, and no citation of files outside it."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TEXT_DIRS = ("python", "docs", "rust", "benches", "tests", "scripts", ".ci")
TEXT_FILES = ("README.md", "CHANGELOG.md", "pyproject.toml", "Cargo.toml")
SUFFIXES = {".py", ".pyi", ".md", ".rs", ".sh", ".toml", ".txt", ""}

# Spelled in pieces so this file does not match itself.
OUTSIDE = [
    re.compile("DES" + "IGN"),
    re.compile("design" + r"\s+brief", re.IGNORECASE),
    re.compile(r"\.\./" + "shared"),
    re.compile("shared/" + "paper"),
]


def _text_files() -> list[Path]:
    files = [ROOT / f for f in TEXT_FILES if (ROOT / f).is_file()]
    for d in TEXT_DIRS:
        for p in sorted((ROOT / d).rglob("*")):
            if p.is_file() and p.suffix in SUFFIXES and "__pycache__" not in p.parts:
                files.append(p)
    return files


def test_no_reference_to_files_outside_the_repository() -> None:
    hits = []
    for path in _text_files():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            if any(p.search(line) for p in OUTSIDE):
                hits.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()[:80]}")
    assert not hits, "references to documents outside the repository:\n" + "\n".join(hits)


def test_docs_links_resolve() -> None:
    """Every relative Markdown link in README.md and docs/ points at a file in the repository."""
    broken = []
    for md in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", md.read_text(encoding="utf-8")):
            if "://" in target:
                continue
            if not (md.parent / target).exists():
                broken.append(f"{md.relative_to(ROOT)} -> {target}")
    assert not broken, broken


def test_licence_file_matches_the_metadata() -> None:
    licence = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert licence.startswith("MIT License")
    assert "the tlfm-rs developers" in licence
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert re.search(r'^license = \{ text = "MIT" \}$', pyproject, re.MULTILINE)
    cargo = (ROOT / "Cargo.toml").read_text(encoding="utf-8")
    assert re.search(r'^license = "MIT"$', cargo, re.MULTILINE)


def test_model_doc_carries_what_the_code_cites() -> None:
    """The equations and tables the code cites live in docs/model.md (spot checks)."""
    text = (ROOT / "docs" / "model.md").read_text(encoding="utf-8")
    for needle in ("6 s⁵ − 15 s⁴ + 10 s³", "(1 + c·ch)", "0.461 N m²", "## Prototype findings",
                   "## Published results", "0.32 / 0.86 / 1.03", "De Luca"):
        assert needle in text, needle


def test_published_results_table_matches_the_report_constant() -> None:
    """docs/model.md's table of the paper's values is the one the report compares against."""
    from tlfm_rs.report import PAPER_RESULTS

    text = (ROOT / "docs" / "model.md").read_text(encoding="utf-8")
    sim = PAPER_RESULTS["simulation"]
    for kg in (0.157, 0.457):
        row = " / ".join(f"{sim[kg][c]['max_link2_error_mm']:g}" for c in ("nampc", "stc", "nac"))
        assert row in text, (kg, row)
