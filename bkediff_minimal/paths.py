"""Where the project keeps things on disk.

`repo_root()` is the checkout (the folder holding `pyproject.toml` above the package) when the package is installed
editable, as the Makefile does. `artifact_root()` is the git-ignored cache `_artifacts/` there (override with the
environment variable ``BKEDIFF_ARTIFACTS``); `results_root()` holds recorded runs, committed under `results/`.
"""
from __future__ import annotations

import os
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def repo_root() -> Path:
    """The checkout that contains this package, or the current directory when installed elsewhere."""
    candidate = _PACKAGE_DIR.parent
    if (candidate / "pyproject.toml").exists():
        return candidate
    return Path.cwd()


def artifact_root() -> Path:
    """Root of the artifact cache (git-ignored); created on first use."""
    root = Path(os.environ.get("BKEDIFF_ARTIFACTS", repo_root() / "_artifacts"))
    root.mkdir(parents=True, exist_ok=True)
    return root


def results_root() -> Path:
    """Root of the recorded results (committed): `results/<experiment>/`."""
    return Path(os.environ.get("BKEDIFF_RESULTS", repo_root() / "results"))


def package_data(name: str) -> Path:
    """A file shipped inside the package (`bkediff_minimal/data/<name>`)."""
    return _PACKAGE_DIR / "data" / name
