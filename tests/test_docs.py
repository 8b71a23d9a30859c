"""The documentation names only what exists: the equation map's functions and tests, the design document's sections.

* every ``bkediff_minimal....`` name in ``docs/EQUATIONS.md`` imports (module, then attributes), every
  ``tests/test_x.py::test_name`` is a test function of that file, every chapter it names is a file;
* every citation of the design document in the library, the chapters, the tests and the benchmarks reads
  ``docs/DESIGN.md, "<section>"`` with a section heading that ``docs/DESIGN.md`` has;
* no tracked file points outside the repository (the optional check beside the checkout excepted).
"""
from __future__ import annotations

import ast
import importlib
import re
import subprocess
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EQUATIONS = ROOT / "docs" / "EQUATIONS.md"
DESIGN = ROOT / "docs" / "DESIGN.md"

NAME = re.compile(r"`(bkediff_minimal(?:\.\w+)+)`")
TEST = re.compile(r"`(tests/test_\w+\.py)::(test_\w+)`")
CHAPTER = re.compile(r"`(book/\w+\.md)`")
CITATION = re.compile(r'(\S*)DESIGN\.md(,?\s+"([^"]+)")?')


def _rows() -> list[str]:
    """Body rows of the map's tables (not the header or the separator)."""
    rows = []
    for line in EQUATIONS.read_text().splitlines():
        if line.startswith("|") and not line.startswith("|---") and not line.startswith("| paper |"):
            rows.append(line)
    return rows


def _resolve(name: str):
    """The object `name` denotes: the longest importable module prefix, then attributes."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(name)


@lru_cache(maxsize=None)
def _test_names(path: str) -> frozenset:
    tree = ast.parse((ROOT / path).read_text())
    return frozenset(n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name.startswith("test_"))


def test_every_row_names_an_implementation_and_a_test():
    rows = _rows()
    assert len(rows) >= 40
    for row in rows:
        assert NAME.search(row) or "not implemented" in row, f"no implementation named in: {row[:100]}"
        assert TEST.search(row) or "no unit test" in row, f"no test named in: {row[:100]}"


def test_every_listed_function_exists():
    missing = []
    for name in sorted({m for row in _rows() for m in NAME.findall(row)}):
        try:
            _resolve(name)
        except (ImportError, AttributeError) as e:
            missing.append(f"{name} ({type(e).__name__}: {e})")
    assert not missing, "docs/EQUATIONS.md names what does not exist: " + "; ".join(missing)


def test_every_listed_test_and_chapter_exists():
    missing = []
    text = EQUATIONS.read_text()
    for path, name in sorted(set(TEST.findall(text))):
        if not (ROOT / path).is_file() or name not in _test_names(path):
            missing.append(f"{path}::{name}")
    missing += [c for c in sorted(set(CHAPTER.findall(text))) if not (ROOT / c).is_file()]
    assert not missing, "docs/EQUATIONS.md names tests or chapters that do not exist: " + ", ".join(missing)


def _sections() -> set[str]:
    return {m.group(1).strip() for m in re.finditer(r"^#{2,4}\s+(.+)$", DESIGN.read_text(), re.M)}


def _cited_files() -> list[Path]:
    files = [p for d in ("bkediff_minimal", "book", "tests", "benchmarks") for p in (ROOT / d).rglob("*")
             if p.suffix in (".py", ".md") and p.is_file() and p.name != Path(__file__).name
             and ".ipynb_checkpoints" not in p.parts]
    return files + [ROOT / "README.md", ROOT / "CONTRIBUTING.md", EQUATIONS]


def test_design_citations_name_existing_sections():
    sections = _sections()
    assert {"Layout", "Profiles", "Artifacts and caching", "Recorded runs", "Tests", "Mathematical conventions",
            "The Kolmogorov residual"} <= sections
    bad = []
    for f in _cited_files():
        if not f.is_file():
            continue
        text = f.read_text(errors="replace")
        for m in CITATION.finditer(text):
            where = f"{f.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1}"
            prefix, section = m.group(1), m.group(3)
            if not prefix.endswith("docs/"):
                bad.append(f"{where}: cite docs/DESIGN.md, not {prefix}DESIGN.md")
            elif section is not None and " ".join(section.split()) not in sections:
                bad.append(f"{where}: no section {section!r} in docs/DESIGN.md")
            elif section is None and (f.suffix == ".py" or f.relative_to(ROOT).parts[0] == "book"):
                bad.append(f"{where}: name the section of docs/DESIGN.md")
    assert not bad, "\n".join(bad)


def _tracked_text_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        out = None
    if out is None or out.returncode != 0 or not out.stdout.strip():
        pytest.skip("not a git checkout")
    keep = (".py", ".md", ".yml", ".yaml", ".toml", ".txt", ".cfg", ".sh", ".bib")
    return [ROOT / p for p in out.stdout.splitlines()
            if p.endswith(keep) and not p.startswith("results/") and (ROOT / p).is_file()]


def test_no_reference_outside_the_repository():
    outside = re.compile(r"\.\./shared|/work/|(?<![\w/.-])notes/")
    allowed = {("tests/test_experiments.py", "../shared")}  # the optional check of the claims list beside a checkout
    bad = []
    for f in _tracked_text_files():
        rel = str(f.relative_to(ROOT))
        if f == Path(__file__).resolve():
            continue
        for i, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            for m in outside.finditer(line):
                if (rel, m.group(0)) not in allowed:
                    bad.append(f"{rel}:{i}: {line.strip()[:100]}")
    assert not bad, "references outside the repository:\n" + "\n".join(bad)
