"""Recorded runs that survive a refactor, honestly: a small deterministic *canary* per recorded experiment.

A recorded experiment (``results/<name>/``) took hours; its numbers must not silently outlive a change of the code
that produced them, yet a docstring edit or a function moved to another file must not throw them away either. Each
recorded experiment therefore stores, beside its results:

* the **fingerprint** of the code that produced it (`provenance.SourceTree.fingerprint`: the meaning hash of every
  module in the import closure and the content hash of every data file and input);
* a **canary**: a `ci`-size, fixed-seed run of the experiment's own code path (for the PushT study: train a few
  steps, roll out, evaluate the residual), split into ordered *stages*, each an ordered dict of arrays, stored in
  ``canary.npz`` with one SHA-256 per stage in ``canary.json``.

`check(name)` then says, per recorded experiment:

* ``current``: the fingerprint is unchanged;
* ``verified``: the source changed but the canary, re-run on this machine, reproduces every stage bit for bit
  (``verified (within 1e-5)`` when it matches only to that relative tolerance, e.g. on another CPU);
* ``stale``: a stage differs; the first such stage and the changed modules in its import closure are named.

``python -m bkediff_minimal canary`` re-runs every canary; CI runs them (``tests/test_recorded_canaries.py``). A
canary runs in a subprocess with one torch thread and a private artifact cache, so that it is deterministic and
can run against another checkout (`record` at the commit that produced the results: ``--tree <worktree>``).
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..paths import repo_root, results_root
from .provenance import SourceTree, changed_modules, current_tree

RTOL, ATOL = 1e-5, 1e-7


@dataclass(frozen=True)
class RecordedExperiment:
    """A recorded experiment: its results folder, the code that produces it and its canary.

    `produced_by`: module names, or script paths relative to the repository (the roots of the import closure);
    `inputs`: files outside the package it reads, relative to the repository; `canary`: ``'path/to/file.py:func'``
    relative to the package folder, a function returning ``{stage: {name: array}}``; `stage_code`: per stage, the
    modules whose closure that stage exercises (to name suspects when it breaks).
    """

    name: str
    produced_by: tuple
    canary: str
    stage_code: dict = field(default_factory=dict)
    inputs: tuple = ()

    def roots(self, root: Path) -> list:
        return [Path(root) / r if r.endswith(".py") else r for r in self.produced_by]

    def input_paths(self, root: Path) -> list[Path]:
        return [Path(root) / p for p in self.inputs]


_PUSHT_STAGES = {"train": ("bkediff_minimal.pusht.train",),
                 "evaluate": ("bkediff_minimal.pusht.evaluate", "bkediff_minimal.pusht.policy"),
                 "residual": ("bkediff_minimal.pusht.diagnostics",)}

RECORDED: dict[str, RecordedExperiment] = {e.name: e for e in (
    RecordedExperiment("pusht", ("bkediff_minimal.pusht.study", "bkediff_minimal.pusht.study_report"),
                       "pusht/canaries.py:study_canary", _PUSHT_STAGES),
    RecordedExperiment("pusht_switch", ("bkediff_minimal.pusht.error_analysis",),
                       "pusht/canaries.py:switch_canary",
                       {"switched_rollout": ("bkediff_minimal.pusht.error_analysis",),
                        "switch_study": ("bkediff_minimal.pusht.error_analysis",)},
                       inputs=("results/pusht/weights/colored-cm.pt", "results/pusht/weights/colored-mse.pt")),
    RecordedExperiment("pusht_protocol", ("bkediff_minimal.pusht.protocol",), "pusht/canaries.py:protocol_canary",
                       {"rollouts": ("bkediff_minimal.pusht.protocol",)},
                       inputs=tuple(f"results/pusht/weights/{a}.pt" for a in
                                    ("white-mse", "colored-mse", "colored-cm-xi", "colored-cm"))),
    RecordedExperiment("pusht_recipe_sweep", ("benchmarks/pusht_recipe_sweep.py",),
                       "pusht/canaries.py:sweep_canary",
                       {"train": ("bkediff_minimal.pusht.train",),
                        "evaluate": ("bkediff_minimal.pusht.evaluate", "bkediff_minimal.pusht.policy")}),
)}


def experiment(name: str) -> RecordedExperiment:
    if name not in RECORDED:
        raise ValueError(f"experiment={name!r} is not a recorded experiment (expected one of {sorted(RECORDED)})")
    return RECORDED[name]


# ------------------------------------------------------------------------------------------ hashing outputs
def stage_digest(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 of a stage's arrays: names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _flatten(stages: dict) -> dict[str, np.ndarray]:
    return {f"{s}/{k}": np.asarray(v) for s, arrs in stages.items() for k, v in arrs.items()}


def _unflatten(flat: dict) -> dict[str, dict[str, np.ndarray]]:
    out: dict[str, dict] = {}
    for key, v in flat.items():
        s, _, k = key.partition("/")
        out.setdefault(s, {})[k] = v
    return out


# --------------------------------------------------------------------------------------------- running
_RUNNER = r"""
import importlib.util, json, sys, numpy as np, torch
torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)
tree, file, func, out = sys.argv[1:5]
sys.path.insert(0, tree)
spec = importlib.util.spec_from_file_location("_bkediff_canary", file)
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
import bkediff_minimal
assert bkediff_minimal.__file__.startswith(tree), f"imported {bkediff_minimal.__file__}, not the tree {tree}"
stages = getattr(mod, func)()
np.savez(out, **{f"{s}/{k}": np.asarray(v) for s, arrs in stages.items() for k, v in arrs.items()})
json.dump(list(stages), open(out + ".order.json", "w"))
"""


def run_canary(name: str, tree: str | Path | None = None, timeout_s: float = 600) -> dict[str, dict]:
    """Run experiment `name`'s canary in a fresh process against the checkout `tree` (default: this one).

    The canary file is always this checkout's (so an older commit can be measured with today's canary); the
    package it imports is `tree`'s. Returns the ordered stages.
    """
    exp = experiment(name)
    tree = Path(tree).resolve() if tree is not None else current_tree().root
    rel, _, func = exp.canary.partition(":")
    file = Path(__file__).resolve().parents[1] / rel
    with tempfile.TemporaryDirectory(prefix="bkediff_canary_") as tmp:
        out = str(Path(tmp) / "canary.npz")
        env = dict(os.environ, BKEDIFF_ARTIFACTS=str(Path(tmp) / "artifacts"), BKEDIFF_PROGRESS="0",
                   BKEDIFF_RESULTS=str(Path(tree) / "results"), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
                   PYTHONPATH=str(tree), BKEDIFF_CANARY_REPO=str(tree))
        r = subprocess.run([sys.executable, "-c", _RUNNER, str(tree), str(file), func, out], env=env,
                           capture_output=True, text=True, timeout=timeout_s, cwd=tmp)
        if r.returncode != 0:
            tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["(no output)"]
            raise RuntimeError(f"canary of {name!r} failed against {tree}: {tail[0]}")
        order = json.loads(Path(out + ".order.json").read_text())
        with np.load(out, allow_pickle=False) as z:
            stages = _unflatten({k: z[k] for k in z.files})
    return {s: stages.get(s, {}) for s in order}


def _git(tree: Path, *args: str) -> str:
    try:
        return subprocess.run(["git", "-C", str(tree), *args], capture_output=True, text=True,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def record(name: str, tree: str | Path | None = None, note: str = "") -> Path:
    """Write ``results/<name>/canary.json`` and ``canary.npz``: the fingerprint of `tree`'s producing code (the
    checkout that produced the recorded results; default this one) and its canary's outputs."""
    from .recorded import machine_description

    exp = experiment(name)
    src = SourceTree(tree) if tree is not None else current_tree()
    t0 = time.perf_counter()
    stages = run_canary(name, src.root)
    wall = time.perf_counter() - t0
    fp = src.fingerprint(exp.roots(src.root), exp.input_paths(src.root))
    folder = results_root() / name
    folder.mkdir(parents=True, exist_ok=True)
    rec = {"experiment": name, "canary": exp.canary, "commit": _git(src.root, "rev-parse", "--short", "HEAD"),
           "fingerprint": fp,
           "stages": [{"name": s, "sha256": stage_digest(a), "arrays": {k: list(np.shape(v)) for k, v in a.items()}}
                      for s, a in stages.items()],
           "machine": machine_description(), "canary_wall_s": round(wall, 2),
           "recorded": time.strftime("%Y-%m-%dT%H:%M:%S"), "note": note}
    _atomic_savez(folder / "canary.npz", _flatten(stages))
    _atomic_text(folder / "canary.json", json.dumps(rec, indent=1))
    return folder / "canary.json"


def _atomic_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def _atomic_savez(path: Path, arrays: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp.npz")
    os.close(fd)
    np.savez_compressed(tmp, **arrays)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def read_record(name: str) -> dict | None:
    p = results_root() / name / "canary.json"
    return json.loads(p.read_text()) if p.exists() else None


# ---------------------------------------------------------------------------------------------- status
def fingerprint_now(name: str) -> dict:
    exp = experiment(name)
    tree = current_tree()
    return tree.fingerprint(exp.roots(_repo()), exp.input_paths(_repo()))


def _repo() -> Path:
    return Path(os.environ.get("BKEDIFF_CANARY_REPO", repo_root()))


def check(name: str, run: bool = True) -> dict:
    """Status of recorded experiment `name`: 'current', 'verified', 'verified (within 1e-5)', 'stale',
    'changed (canary not run)' or 'no canary recorded', with 'changed' (modules and data files whose hash differs
    from the producing code's), and for 'stale' the first differing 'stage' and its 'suspects'."""
    exp = experiment(name)
    rec = read_record(name)
    if rec is None:
        return {"experiment": name, "status": "no canary recorded", "changed": [], "detail":
                f"run `python -m bkediff_minimal canary --record {name}` at the commit that produced it"}
    now = fingerprint_now(name)
    changed = changed_modules(rec["fingerprint"], now)
    out = {"experiment": name, "changed": changed, "recorded_commit": rec.get("commit", "")}
    if now["hash"] == rec["fingerprint"]["hash"]:
        return {**out, "status": "current", "detail": "the producing code is the code that ran"}
    if not run:
        return {**out, "status": "changed (canary not run)", "detail": f"{len(changed)} files changed"}
    t0 = time.perf_counter()
    new = run_canary(name)
    with np.load(results_root() / name / "canary.npz", allow_pickle=False) as z:
        old = _unflatten({k: z[k] for k in z.files})
    out["canary_wall_s"] = round(time.perf_counter() - t0, 2)
    tolerant = False
    passed: list[str] = []
    for st in rec["stages"]:
        s = st["name"]
        a, b = old.get(s, {}), new.get(s, {})
        if stage_digest(b) == st["sha256"]:
            passed.append(s)
            continue
        same_shape = set(a) == set(b) and all(np.shape(a[k]) == np.shape(b[k]) for k in a)
        if same_shape and all(np.allclose(np.asarray(a[k], float), np.asarray(b[k], float), rtol=RTOL, atol=ATOL,
                                          equal_nan=True) for k in a):
            tolerant = True
            passed.append(s)
            continue
        suspects = _suspects(exp, s, passed, changed)
        worst = _worst(a, b) if same_shape else "arrays differ in names or shapes"
        return {**out, "status": "stale", "stage": s, "suspects": suspects,
                "detail": f"canary stage {s!r} differs ({worst}); changed in its closure: "
                          f"{', '.join(suspects) or 'none found (a data file or the environment?)'}"}
    status = "verified (within 1e-5)" if tolerant else "verified"
    return {**out, "status": status, "detail": f"source changed ({len(changed)} files), canary reproduces"}


def _suspects(exp: RecordedExperiment, stage: str, passed: list[str], changed: list[str]) -> list[str]:
    tree = current_tree()
    mods = set(tree.closure(exp.stage_code.get(stage, exp.roots(_repo()))))
    cleared = set()
    for s in passed:  # modules whose change an earlier, reproducing stage already exercised
        cleared |= set(tree.closure(exp.stage_code.get(s, ())))
    inside = [c for c in changed if c in mods or c.endswith((".npz", ".pt", ".json", ".md"))]
    narrow = [c for c in inside if c not in cleared]
    return narrow or inside


def _worst(a: dict, b: dict) -> str:
    worst, where = 0.0, ""
    for k in a:
        x, y = np.asarray(a[k], float), np.asarray(b[k], float)
        d = float(np.nanmax(np.abs(x - y))) if x.size else 0.0
        if d > worst or not where:
            worst, where = d, k
    return f"largest difference {worst:.3g} in {where!r}"


def check_all(run: bool = True, jobs: int | None = None) -> list[dict]:
    """`check` of every recorded experiment; the canaries (one process each, one thread) run `jobs` at a time
    (default: the machine's cores)."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = max(1, min(len(RECORDED), jobs or os.cpu_count() or 1))
    with ThreadPoolExecutor(jobs) as pool:
        return list(pool.map(lambda n: check(n, run=run), RECORDED))


def main(argv: list[str] | None = None) -> int:
    """``python -m bkediff_minimal canary [--record NAME [--tree PATH] [--note TEXT]] [--no-run]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m bkediff_minimal canary",
                                description="check (default) or record the canaries of the recorded experiments")
    p.add_argument("--record", metavar="NAME", help=f"record NAME's canary (one of {sorted(RECORDED)})")
    p.add_argument("--tree", help="the checkout that produced the recorded results (default: this one)")
    p.add_argument("--note", default="")
    p.add_argument("--no-run", action="store_true", help="compare fingerprints only, run no canary")
    a = p.parse_args(argv)
    if a.record:
        experiment(a.record)
        print(record(a.record, a.tree, a.note))
        return 0
    bad = 0
    for r in check_all(run=not a.no_run):
        print(f"{r['experiment']:<20} {r['status']:<24} {r['detail']}")
        bad += r["status"] == "stale"
    return 1 if bad else 0



def check_cached(name: str, run: bool = True) -> dict:
    """`check` once per (today's fingerprint, recorded canary): a book build pays for each canary at most once."""
    from .artifacts import cached

    rec = read_record(name)
    if rec is None or not run:
        return check(name, run=False)
    key = {"experiment": name, "now": fingerprint_now(name)["hash"], "recorded": [s["sha256"] for s in rec["stages"]]}
    res = cached(f"canary_check/{name}", key, lambda work: check(name))
    return {k: v for k, v in res.items() if not k.startswith("_")}
