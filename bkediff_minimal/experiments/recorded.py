"""Recorded runs (DESIGN.md, "Recorded runs"): results too expensive for a book build, committed with provenance.

A recorded run lives in ``results/<experiment>/``: its metrics and curves (JSON/NPZ written by the producing
command), its claim records (``claims/<id>.json``, via ``report.record(..., recorded=True)``), and
``provenance.json`` written here: config, commit, source hash of the producing modules, machine and wall time.
`is_stale` tells whether the producing source has changed since. Only the producing command writes these files.
"""
from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any, Iterable

from ..paths import results_root
from .artifacts import _config_json, source_hash


def machine_description() -> dict[str, Any]:
    """What ran it: CPU model, core count, torch threads and device, OS and Python."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"cpu": cpu, "cores": os.cpu_count(), "os": platform.platform(), "python": platform.python_version()}
    try:
        import torch

        info.update(torch=torch.__version__, torch_threads=torch.get_num_threads(),
                    gpu=torch.cuda.get_device_name(0) if torch.cuda.is_available() else None)
    except ImportError:
        pass
    return info


def write_provenance(experiment: str, config: Any, modules: Iterable, wall_s: float, **extra: Any) -> Path:
    """Write ``results/<experiment>/provenance.json`` for a finished recorded run."""
    from ..report import _git_commit

    modules = list(modules)
    folder = results_root() / experiment
    folder.mkdir(parents=True, exist_ok=True)
    prov = {
        "experiment": experiment,
        "config": json.loads(_config_json(config)),
        "commit": _git_commit(),
        "modules": [m if isinstance(m, str) else m.__name__ for m in modules],
        "source_hash": source_hash(modules),
        "machine": machine_description(),
        "wall_s": float(wall_s),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        **extra,
    }
    path = folder / "provenance.json"
    path.write_text(json.dumps(prov, indent=1, default=str))
    return path


def read_provenance(experiment: str) -> dict | None:
    path = results_root() / experiment / "provenance.json"
    return json.loads(path.read_text()) if path.exists() else None


def is_stale(experiment: str) -> bool:
    """True when the recorded run's producing source differs from the current source (or it has no record)."""
    prov = read_provenance(experiment)
    if prov is None:
        return True
    try:
        return source_hash(prov["modules"]) != prov["source_hash"]
    except Exception:
        return True
