"""Recorded runs (docs/DESIGN.md, "Recorded runs"): results too expensive for a book build, committed with provenance.

A recorded run lives in ``results/<experiment>/``: its metrics and curves (JSON/NPZ written by the producing
command), its claim records (``claims/<id>.json``, via ``report.record(..., recorded=True)``), ``provenance.json``
written here (config, commit, the fingerprint of the producing code, machine and wall time) and its canary
(``canary.json``/``canary.npz``, `experiments.canary`). `status` says whether the recorded numbers still belong to
today's code: current, verified by the canary, or stale. Only the producing command writes these files.
"""
from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path
from typing import Any, Iterable

from ..paths import repo_root, results_root
from .artifacts import atomic_write_text, config_json
from .canary import OK_STATUSES, RECORDED, check_cached
from .machine import machine_description
from .provenance import changed_modules, current_tree, fingerprint_of


def git_commit() -> str:
    """Short hash of the checkout's HEAD ('' outside git), with '+' when the working tree has changes."""
    try:
        root = str(repo_root())
        head = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return head + ("+" if head and dirty else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def write_provenance(experiment: str, config: Any, produced_by: Iterable[Any], wall_s: float,
                     inputs: Iterable[str | os.PathLike] = (), **extra: Any) -> Path:
    """Write ``results/<experiment>/provenance.json`` for a finished recorded run.

    `produced_by`: the functions, modules or scripts that produced it (their import closure is fingerprinted);
    `inputs`: files outside the package it read. Record its canary afterwards (`experiments.canary.record`).
    """
    fp = fingerprint_of(*produced_by, inputs=inputs)
    folder = results_root() / experiment
    prov = {
        "experiment": experiment,
        "config": json.loads(config_json(config)),
        "commit": git_commit(),
        "fingerprint": fp,
        "machine": machine_description(),
        "wall_s": float(wall_s),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        **extra,
    }
    return atomic_write_text(folder / "provenance.json", json.dumps(prov, indent=1, default=str))


def read_provenance(experiment: str) -> dict | None:
    """The recorded ``provenance.json`` of `experiment` (its results folder), or None where there is none."""
    path = results_root() / experiment / "provenance.json"
    return json.loads(path.read_text()) if path.exists() else None


def status(experiment: str, run: bool = True) -> dict:
    """The recorded experiment's standing against today's code: for an experiment with a canary
    (`experiments.canary.RECORDED`) its check (cached per source); otherwise 'current' while the fingerprint in
    its provenance is unchanged, else 'stale' (nothing can verify it), with the changed files."""
    if experiment in RECORDED:
        return check_cached(experiment, run=run)
    prov = read_provenance(experiment)
    if prov is None or "fingerprint" not in prov:
        return {"experiment": experiment, "status": "stale", "changed": [], "detail": "no fingerprint recorded"}
    fp = prov["fingerprint"]
    changed = changed_modules(fp, current_tree().rehash(fp))
    return {"experiment": experiment, "status": "stale" if changed else "current", "changed": changed,
            "detail": f"changed: {', '.join(changed)}" if changed else "the producing code is the code that ran"}


def is_stale(experiment: str) -> bool:
    """True when the recorded run cannot be vouched for: no record, or its canary no longer reproduces."""
    if read_provenance(experiment) is None:
        return True
    return status(experiment)["status"] not in OK_STATUSES
