"""Notebook tests: every chapter of `_toc.yml`, converted from MyST to .ipynb and run with ``pytest --nbval-lax``.

nbval-lax fails only on errors, so chapters carry assertion cells that check what they claim. Run under
``BKEDIFF_PROFILE=ci`` (the Makefile does). Pass chapter stems to run only those:
``python tests/run_notebooks.py 02_mercer_spectra``.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def toc_chapters() -> list[Path]:
    """Chapter files of `_toc.yml`, in book order."""
    from bkediff_minimal.experiments.chapter import book_chapters, chapter_path

    return [chapter_path(stem) for stem in book_chapters()]


def main(argv: list[str]) -> int:
    chapters = toc_chapters()
    if argv:  # chapter stems of the toc, or paths of chapter files (also ones not yet in the toc)
        chapters = [c for c in chapters if c.stem in argv] + [Path(a).resolve() for a in argv if a.endswith(".md")]
    os.environ.setdefault("BKEDIFF_PROFILE", "ci")
    with tempfile.TemporaryDirectory(prefix="bkediff_nb_") as tmp:
        notebooks = []
        for ch in chapters:
            out = Path(tmp) / (ch.stem + ".ipynb")
            subprocess.run([sys.executable, "-m", "jupytext", "--quiet", "--to", "ipynb", "-o", str(out), str(ch)],
                           check=True)
            notebooks.append(str(out))
        cmd = [sys.executable, "-m", "pytest", "--nbval-lax", "--nbval-current-env", "--nbval-cell-timeout=900",
               "-p", "no:cacheprovider", "-o", "testpaths=", *notebooks]
        print("running", len(notebooks), "chapter notebooks under BKEDIFF_PROFILE=" + os.environ["BKEDIFF_PROFILE"])
        return subprocess.run(cmd, cwd=tmp).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
