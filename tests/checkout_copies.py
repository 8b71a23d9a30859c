"""Copies of the checkout for tests that edit the library and rerun it in a fresh process (provenance, canaries)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

from bkediff_minimal.paths import repo_root

REPO = repo_root()


def copy_checkout(dst: Path, results: bool = False) -> Path:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(REPO / "bkediff_minimal", dst / "bkediff_minimal", ignore=ignore)
    shutil.copytree(REPO / "benchmarks", dst / "benchmarks", ignore=ignore)
    shutil.copy(REPO / "pyproject.toml", dst / "pyproject.toml")
    if results:
        shutil.copytree(REPO / "results", dst / "results")
    return dst


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert text.count(old) >= 1, f"{old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


def run_in(tree: Path, code: str, timeout: float = 300) -> str:
    env = dict(os.environ, PYTHONPATH=str(tree), BKEDIFF_RESULTS=str(tree / "results"), BKEDIFF_PROGRESS="0",
               BKEDIFF_ARTIFACTS=str(tree / "_artifacts"), OMP_NUM_THREADS="1")
    code = "import torch\ntorch.set_num_threads(1)\n" + textwrap.dedent(code)  # small tensors: one thread
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=tree, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout
