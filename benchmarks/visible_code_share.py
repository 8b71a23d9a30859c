"""Share of visible code in each chapter: the code a reader meets on the rendered page, over all non-blank lines.

A code cell counts as visible unless its tags fold or remove its source (hide-input, hide-cell, remove-input,
remove-cell); the denominator is every non-blank line of the chapter's cells, Markdown and code, without the
front matter. Prints a table of every chapter of ``_toc.yml`` (or of the chapter files given) and the total of the
Theory part (without its problem set):

    .venv/bin/python benchmarks/visible_code_share.py [book/01_gaussian_measures.md ...]
"""
from __future__ import annotations

import sys
from pathlib import Path

import jupytext
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from run_notebooks import toc_chapters  # noqa: E402

FOLDED = {"hide-input", "hide-cell", "remove-input", "remove-cell"}


def share(path: Path) -> dict:
    """Non-blank lines of a chapter: total, visible code, folded code, Markdown."""
    nb = jupytext.read(path)
    out = {"total": 0, "visible_code": 0, "folded_code": 0, "markdown": 0}
    for cell in nb.cells:
        n = sum(1 for line in cell.source.splitlines() if line.strip())
        out["total"] += n
        if cell.cell_type == "code":
            folded = FOLDED & set(cell.metadata.get("tags", []))
            out["folded_code" if folded else "visible_code"] += n
        else:
            out["markdown"] += n
    out["share"] = out["visible_code"] / out["total"] if out["total"] else 0.0
    return out


def theory_stems() -> list[str]:
    """Stems of the chapters of the Theory part of `_toc.yml`."""
    toc = yaml.safe_load((ROOT / "_toc.yml").read_text())
    part = next((p for p in toc.get("parts", []) if p.get("caption") == "Theory"), {"chapters": []})
    return [Path(c["file"]).stem for c in part["chapters"]]


def main(argv: list[str]) -> int:
    chapters = [Path(a).resolve() for a in argv] if argv else toc_chapters()
    rows = {c.stem: share(c) for c in chapters}
    print(f"{'chapter':28s} {'lines':>6s} {'visible code':>13s} {'folded code':>12s} {'share':>6s}")
    for stem, r in rows.items():
        print(f"{stem:28s} {r['total']:6d} {r['visible_code']:13d} {r['folded_code']:12d} {r['share']:6.0%}")
    theory = [rows[s] for s in theory_stems() if s in rows and not s.startswith("09")]
    if theory:
        vis, tot = sum(r["visible_code"] for r in theory), sum(r["total"] for r in theory)
        print(f"{'Theory part (no problem set)':28s} {tot:6d} {vis:13d} {'':12s} {vis / tot:6.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
