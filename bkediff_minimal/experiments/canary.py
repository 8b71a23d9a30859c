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

* ``current``: the fingerprint is unchanged (the same code; nothing is run);
* ``verified``: the source changed but the canary, re-run on this machine, reproduces every stage bit for bit;
* ``verified (within tolerance)``: every stage agrees within its *measured* tolerance (`tolerances`), as it must
  on another processor, where torch, oneDNN, MKL and libm take other arithmetic paths (`experiments.machine`);
* ``differs``: a stage differs beyond its tolerance, no module in that stage's closure changed, and this machine
  is not the recording one: its arithmetic differs (the size is given), not the code;
* ``stale``: a stage differs beyond its tolerance and the code in its closure changed; the first such stage and
  the changed modules in its import closure are named.

The tolerances are not chosen: ``python -m bkediff_minimal canary --measure-tolerances`` runs every canary under
each instruction-set setting of `experiments.machine.ISA_SETTINGS` on this machine, compares those runs with each
other and with the recorded canary (made on the recording machine), and writes ``results/canary_tolerances.json``:
per stage the largest normwise relative difference measured (``max |a - b| / max |a|`` over an array, the largest
over its arrays and every pair of machines) and the tolerance, `MARGIN` times that. Integer arrays (seeds,
lengths, success steps) must agree exactly. The canaries' rollouts are kept short (24 steps) so that they stay at
arithmetic distance; a long closed-loop rollout is chaotic and is never compared across machines.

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
from .artifacts import cached, read_arrays, read_json_file
from .machine import ISA_SETTINGS, describe, machine_description, same_arithmetic
from .provenance import SourceTree, changed_modules, current_tree

OK_STATUSES = ("current", "verified", "verified (within tolerance)")  # the statuses that vouch for a record
MARGIN = 10.0  # tolerance = MARGIN x the largest difference measured between instruction sets
TOLERANCES_FILE = "canary_tolerances.json"  # under results/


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
    RecordedExperiment("pusht_vision", ("bkediff_minimal.pusht.study", "bkediff_minimal.pusht.study_report"),
                       "pusht/canaries.py:vision_canary", _PUSHT_STAGES | {"train": ("bkediff_minimal.pusht.train",
                                                                                    "bkediff_minimal.pusht.frames")}),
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
    RecordedExperiment("conwip_forecasters", ("bkediff_minimal.conwip.forecast_sweep",),
                       "conwip/canaries.py:forecaster_canary",
                       {"train": ("bkediff_minimal.conwip.forecasters",),
                        "evaluate": ("bkediff_minimal.conwip.forecast_eval",)}),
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


def run_canary(name: str, tree: str | Path | None = None, timeout_s: float = 600,
               isa: str = "native") -> dict[str, dict]:
    """Run experiment `name`'s canary in a fresh process against the checkout `tree` (default: this one), with
    the kernels of `isa` (a key of `experiments.machine.ISA_SETTINGS`; 'native' leaves the environment as it is).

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
                   PYTHONPATH=str(tree), BKEDIFF_CANARY_REPO=str(tree), **ISA_SETTINGS[isa])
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
    return read_json_file(p, "a canary record written by `canary --record`") if p.exists() else None


# ---------------------------------------------------------------------------------------------- status
def fingerprint_now(name: str) -> dict:
    exp = experiment(name)
    tree = current_tree()
    return tree.fingerprint(exp.roots(_repo()), exp.input_paths(_repo()))


def _repo() -> Path:
    return Path(os.environ.get("BKEDIFF_CANARY_REPO", repo_root()))


def normwise_difference(a, b) -> float:
    """``max |a - b| / max(|a|, |b|)`` over one array: a difference relative to the array's size, so that entries
    near zero (a weight, an early reward) do not inflate it; 0 for equal arrays, inf for other shapes or NaNs
    in one place only."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if x.shape != y.shape:
        return float("inf")
    if x.size == 0:
        return 0.0
    nan = np.isnan(x) | np.isnan(y)
    if (np.isnan(x) != np.isnan(y)).any():
        return float("inf")
    x, y = x[~nan], y[~nan]
    if x.size == 0:
        return 0.0
    d = float(np.max(np.abs(x - y)))
    scale = float(max(np.max(np.abs(x)), np.max(np.abs(y))))
    return d / scale if scale > 0 else d


def stage_difference(a: dict, b: dict) -> tuple[float, str, bool]:
    """The largest `normwise_difference` over a stage's arrays, where it is, and whether an integer array (which
    must agree exactly) or the arrays' names or shapes differ."""
    if set(a) != set(b) or any(np.shape(a[k]) != np.shape(b[k]) for k in a):
        return float("inf"), "arrays differ in names or shapes", True
    worst, where, exact_broken = 0.0, "", False
    for k in sorted(a):
        d = normwise_difference(a[k], b[k])
        if np.asarray(a[k]).dtype.kind in "iub" and d > 0:
            exact_broken = True
        if d > worst or not where:
            worst, where = d, k
    return worst, where, exact_broken


def read_tolerances() -> dict:
    """``results/canary_tolerances.json`` (`measure_tolerances`): {experiment: {stage: tolerance}} and how each was
    measured; empty where it is missing (then only bit-identical canaries verify)."""
    p = results_root() / TOLERANCES_FILE
    return read_json_file(p, "the table written by `canary --measure-tolerances`") if p.exists() else {}


def stage_tolerance(name: str, stage: str, table: dict | None = None) -> float:
    """The measured tolerance of `name`'s canary stage `stage` (0 where none was measured: bits must agree)."""
    table = read_tolerances() if table is None else table
    return float(table.get("experiments", {}).get(name, {}).get(stage, {}).get("tolerance", 0.0))


def compare(exp: RecordedExperiment, rec: dict, old: dict, new: dict, changed: list[str], tolerances: dict,
            machine_now: dict | None = None) -> dict:
    """Decide a canary re-run `new` against the recorded `old` (`rec`: its canary.json) stage by stage: bit for
    bit, else within the stage's measured tolerance, else 'differs' (another machine, no changed module in the
    stage's closure) or 'stale'. Pure: `check` runs the canary and calls it; the tests call it directly."""
    same_machine = same_arithmetic(rec.get("machine"), machine_now)
    here = describe(machine_now or machine_description())
    where_from = f"recorded on {describe(rec.get('machine'))}; this machine: {here}"
    tolerant, passed, worst_ok = False, [], 0.0
    for st in rec["stages"]:
        s = st["name"]
        a, b = old.get(s, {}), new.get(s, {})
        if stage_digest(b) == st["sha256"]:
            passed.append(s)
            continue
        tol = stage_tolerance(exp.name, s, tolerances)
        worst, where, exact_broken = stage_difference(a, b)
        if not exact_broken and worst <= tol:
            tolerant, worst_ok = True, max(worst_ok, worst / tol if tol else 0.0)
            passed.append(s)
            continue
        suspects = _suspects(exp, s, passed, changed)
        size = f"largest normwise difference {worst:.3g} in {where!r}, tolerance {tol:.3g}"
        if not suspects and not same_machine:
            return {"status": "differs", "stage": s, "suspects": [], "same_machine": False,
                    "detail": f"canary stage {s!r} differs ({size}) and no module in its closure changed: this "
                              f"machine's arithmetic differs from the recording machine's ({where_from})"}
        machine = "" if same_machine else f"; also another machine ({where_from})"
        return {"status": "stale", "stage": s, "suspects": suspects, "same_machine": same_machine,
                "detail": f"canary stage {s!r} differs ({size}); changed in its closure: "
                          f"{', '.join(suspects) or 'none found (a data file or the environment?)'}{machine}"}
    if tolerant:
        return {"status": "verified (within tolerance)", "same_machine": same_machine,
                "detail": f"source changed ({len(changed)} files), canary reproduces within the measured tolerance "
                          f"(at most {worst_ok:.2g} of it; {where_from})"}
    return {"status": "verified", "same_machine": same_machine,
            "detail": f"source changed ({len(changed)} files), canary reproduces bit for bit"}


def check(name: str, run: bool = True) -> dict:
    """Status of recorded experiment `name` (see the module docstring): 'current', 'verified', 'verified (within
    tolerance)', 'differs', 'stale', 'changed (canary not run)' or 'no canary recorded', with 'changed' (modules
    and data files whose hash differs from the producing code's), and for 'stale' the first differing 'stage' and
    its 'suspects'."""
    exp = experiment(name)
    rec = read_record(name)
    if rec is None:
        return {"experiment": name, "status": "no canary recorded", "changed": [], "detail":
                f"run `python -m bkediff_minimal canary --record {name}` at the commit that produced it"}
    now = fingerprint_now(name)
    changed = changed_modules(rec["fingerprint"], now)
    out = {"experiment": name, "changed": changed, "recorded_commit": rec.get("commit", ""),
           "recorded_machine": rec.get("machine")}
    if now["hash"] == rec["fingerprint"]["hash"]:
        return {**out, "status": "current", "detail": "the producing code is the code that ran"}
    if not run:
        return {**out, "status": "changed (canary not run)", "detail": f"{len(changed)} files changed"}
    t0 = time.perf_counter()
    new = run_canary(name)
    old = _unflatten(read_arrays(results_root() / name / "canary.npz", "the canary arrays of `canary --record`"))
    out["canary_wall_s"] = round(time.perf_counter() - t0, 2)
    return {**out, **compare(exp, rec, old, new, changed, read_tolerances())}


def _suspects(exp: RecordedExperiment, stage: str, passed: list[str], changed: list[str]) -> list[str]:
    tree = current_tree()
    mods = set(tree.closure(exp.stage_code.get(stage, exp.roots(_repo()))))
    cleared = set()
    for s in passed:  # modules whose change an earlier, reproducing stage already exercised
        cleared |= set(tree.closure(exp.stage_code.get(s, ())))
    inside = [c for c in changed if c in mods or c.endswith((".npz", ".pt", ".json", ".md"))]
    narrow = [c for c in inside if c not in cleared]
    return narrow or inside


def measure_tolerances(names: list[str] | None = None, settings: tuple = tuple(ISA_SETTINGS), log=print) -> Path:
    """Measure how far the canaries move between instruction sets and write ``results/canary_tolerances.json``.

    Every canary of `names` (default all) runs once per setting of `settings` on this machine; each pair of
    those runs, and each run against the recorded canary (the recording machine's), gives per stage the largest
    `stage_difference`. The tolerance of a stage is `MARGIN` times the largest of them. Run it on code whose
    canaries reproduce their records (`check` says current or verified), else a code change is measured too.
    """
    names = list(RECORDED) if names is None else [experiment(n).name for n in names]
    runs: dict[str, dict[str, dict]] = {}
    for isa in settings:
        for n in names:
            log(f"canary {n} under {isa}")
            runs.setdefault(n, {})[isa] = run_canary(n, isa=isa)
    old = read_tolerances()
    table: dict = {"margin": MARGIN, "measured_on": machine_description(),
                   "settings": {k: ISA_SETTINGS[k] for k in settings}, "commit": _git(current_tree().root,
                                                                                      "rev-parse", "--short", "HEAD"),
                   "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "recorded_on": {}, "experiments": {}}
    for n in names:
        rec = read_record(n)
        versions = dict(runs[n])
        if rec is not None:
            versions["recorded"] = _unflatten(read_arrays(results_root() / n / "canary.npz"))
            table["recorded_on"][n] = rec.get("machine")
        labels = list(versions)
        rows = {}
        for stage in versions[labels[0]]:
            worst = {"largest": 0.0, "where": "", "between": ""}
            for i, x in enumerate(labels):
                for y in labels[i + 1:]:
                    d, where, _ = stage_difference(versions[x].get(stage, {}), versions[y].get(stage, {}))
                    if d > worst["largest"] or not worst["between"]:
                        worst = {"largest": d, "where": where, "between": f"{x} vs {y}"}
            if not np.isfinite(worst["largest"]):
                raise RuntimeError(f"canary {n!r}, stage {stage!r}: {worst['where']} between {worst['between']}")
            rows[stage] = {**worst, "tolerance": MARGIN * worst["largest"]}
        table["experiments"][n] = rows
    if set(names) != set(RECORDED) and old:  # a part measured anew: the other experiments keep their rows
        table["experiments"] = {**old.get("experiments", {}), **table["experiments"]}
        table["recorded_on"] = {**old.get("recorded_on", {}), **table["recorded_on"]}
        table["parts"] = {**old.get("parts", {}), **{n: {"commit": table["commit"], "time": table["time"]}
                                                     for n in names}}
    path = results_root() / TOLERANCES_FILE
    _atomic_text(path, json.dumps(table, indent=1))
    return path


def check_all(run: bool = True, jobs: int | None = None) -> list[dict]:
    """`check` of every recorded experiment; the canaries (one process each, one thread) run `jobs` at a time
    (default: the machine's cores)."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = max(1, min(len(RECORDED), jobs or os.cpu_count() or 1))
    with ThreadPoolExecutor(jobs) as pool:
        return list(pool.map(lambda n: check(n, run=run), RECORDED))


def main(record_name: str | None = None, tree: str | None = None, note: str = "", no_run: bool = False,
         tolerances: list[str] | None = None) -> int:
    """``python -m bkediff_minimal canary`` (its parser is `cli`'s): check every canary (default), record one
    (`record_name`, against `tree`), or measure the tolerances of the experiments `tolerances` names. Exit 1 if a
    check does not vouch."""
    if tolerances:
        path = measure_tolerances(tolerances)
        for n, rows in read_tolerances()["experiments"].items():
            for s, r in rows.items():
                print(f"{n:<20} {s:<18} largest {r['largest']:.3g} ({r['between']}, {r['where']}) -> "
                      f"tolerance {r['tolerance']:.3g}")
        print(path)
        return 0
    if record_name:
        print(record(record_name, tree, note))
        return 0
    bad = 0
    for r in check_all(run=not no_run):
        print(f"{r['experiment']:<20} {r['status']:<28} {r['detail']}")
        bad += r["status"] not in OK_STATUSES
    return 1 if bad else 0


def check_cached(name: str, run: bool = True) -> dict:
    """`check` once per (today's fingerprint, recorded canary): a book build pays for each canary at most once."""
    rec = read_record(name)
    if rec is None or not run:
        return check(name, run=False)
    m = machine_description()  # another instruction set (forced or not) computes other bits: its own check
    key = {"experiment": name, "now": fingerprint_now(name)["hash"], "recorded": [s["sha256"] for s in rec["stages"]],
           "arithmetic": {k: m.get(k) for k in ("cpu", "torch", "torch_isa", "isa_overrides", "numpy")},
           "tolerances": read_tolerances().get("experiments", {}).get(name, {})}
    res = cached(f"canary_check/{name}", key, lambda work: check(name))
    return {k: v for k, v in res.items() if not k.startswith("_")}
