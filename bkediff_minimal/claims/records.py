"""Claim records on disk: the claims list, the statuses, and where a record is written.

A record is a small JSON file per claim id (`write_record`):

* a chapter's record (any profile) goes to ``_artifacts/claims/<profile>/<id>.json`` (the build's own, git-ignored);
  when ``BKEDIFF_RECORD_CLAIMS`` names the profile (``make book`` sets it to ``book``; ``python -m bkediff_minimal
  claims --record`` to the profile it runs), the same record is also written to ``results/claims/<profile>/``,
  where a clone finds it (committed);
* a recorded experiment's record (``recorded=True``: the ``full`` PushT study) goes to
  ``results/<experiment>/claims/<id>.json``.

Every record carries the commit, the config (or the profile it follows from), the machine that computed it
(`experiments.machine.machine_description`: CPU, the kernels torch chose, threads, versions) and the *fingerprint* of the code that produced it (`experiments.provenance`; by default the
project modules the process has imported, less the ones that only display or write results, `NOT_MEASURING`) and
the *rule fingerprint* of the claim rule that decided its status (`claims.registry`), so that the report can say
which module changed since.
"""
from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from ..experiments.artifacts import atomic_write_text, config_json
from ..experiments.config import current_profile
from ..experiments.machine import machine_description
from ..experiments.provenance import current_tree, fingerprint_of, loaded_project_modules
from ..experiments.recorded import git_commit
from ..paths import artifact_root, package_data, results_root

STATUSES = ("reproduced", "partly", "not reproduced", "ill-defined in the paper")
RECORD_ENV = "BKEDIFF_RECORD_CLAIMS"  # comma-separated profiles whose chapter records also go to results/claims/
# Claims whose number is a time (M8's detector latency, M16's simulator and training speed): decided on the value
# of the machine that recorded it, and always shown with that machine (the report puts this machine beside it).
TIMING_CLAIMS = ("M8", "M16")
RECORDED_PROFILE = "book"  # the profile whose recorded chapter records a clone ships
LOG_ENV = "BKEDIFF_CLAIMS_LOG"  # a file each written record's id is appended to (how the claims command counts)
# Modules a chapter imports that only display, dispatch or write results: not part of what produced a number.
NOT_MEASURING = ("bkediff_minimal.report", "bkediff_minimal.cli", "bkediff_minimal.__main__", "bkediff_minimal.web",
                 "bkediff_minimal.experiments.chapter",
                 # figures and Markdown tables of the chapters (pusht.tables reads the report to show claim rows)
                 "bkediff_minimal.pusht.tables", "bkediff_minimal.pusht.plots", "bkediff_minimal.conwip.plots",
                 "bkediff_minimal.hj.plots")


@dataclass(frozen=True)
class Claim:
    id: str
    section: str
    claim: str
    paper_value: str


def load_claims() -> list[Claim]:
    """Parse the claim tables of ``claims.md`` in document order."""
    claims, section = [], ""
    for line in package_data("claims.md").read_text().splitlines():
        if line.startswith("## "):
            section = line[3:].strip()
        m = re.match(r"^\|\s*([TPM]\d+)\s*\|(.*)\|(.*)\|\s*$", line)
        if m:
            claims.append(Claim(m.group(1), section, m.group(2).strip(), m.group(3).strip()))
    return claims


def claim(claim_id: str) -> Claim:
    for c in load_claims():
        if c.id == claim_id:
            return c
    raise KeyError(f"claim_id={claim_id!r} is not in claims.md")


def live_dir(profile: str) -> Path:
    """``_artifacts/claims/<profile>/``: the records of this machine's chapter runs."""
    return artifact_root() / "claims" / profile


def recorded_dir(profile: str) -> Path:
    """``results/claims/<profile>/``: the committed records of a whole-book run in `profile`."""
    return results_root() / "claims" / profile


def recording_profiles() -> list[str]:
    """Profiles named by ``BKEDIFF_RECORD_CLAIMS`` (empty: chapter records stay in ``_artifacts/``)."""
    return [p.strip() for p in os.environ.get(RECORD_ENV, "").split(",") if p.strip()]


def rule_fingerprint(*rules: Any) -> dict:
    """Fingerprint of the claim rules `rules` (functions): the meaning hash of each module of the claims package in
    their import closure. Infrastructure outside the package (provenance, paths) is not part of a rule, so a change
    there leaves recorded decisions standing; a change to a rule, its thresholds or the statistics it uses does not."""
    import hashlib


    tree = current_tree()
    roots = sorted({getattr(r, "__module__", r) for r in rules})
    mods = [m for m in tree.closure(roots) if m.startswith(__package__ + ".") or m == __package__]
    modules = {m: tree.module_hash(m) for m in mods}
    h = hashlib.sha256("".join(f"m {k} {v}\n" for k, v in sorted(modules.items())).encode()).hexdigest()[:16]
    return {"hash": h, "modules": modules, "data": {}}


def measuring_modules() -> list[str]:
    """The project modules imported so far, less `NOT_MEASURING`: the default roots of a record's fingerprint."""
    return [m for m in loaded_project_modules()
            if not any(m == x or m.startswith(x + ".") for x in NOT_MEASURING)]


def write_record(claim_id: str, measured: str, *, status: str, note: str = "", value: Any = None,
                 seeds: Iterable[int] | str = (), produced_by: Iterable[Any] = (), rule_code: Iterable[Any] = (),
                 experiment: str = "", profile: str | None = None, recorded: bool = False,
                 config: Any = None, machine: dict | None = None) -> Path:
    """Write one claim record (see the module docstring); returns the path of the primary record.

    `config`: the experiment's config (an `ExperimentConfig` or plain data); a chapter's record, whose configs all
    follow from its profile, records ``{"profile": ...}``. `machine`: the machine that computed the numbers when
    that is not this one (a recorded experiment's claims re-derived elsewhere from its files)."""
    claim(claim_id)  # validates the id
    if status not in STATUSES:
        raise ValueError(f"status={status!r}; expected one of {STATUSES}")
    prof = current_profile() if profile is None else profile
    produced_by = list(produced_by) or measuring_modules()
    rule_code = list(rule_code)
    rec = {
        "id": claim_id,
        "measured": str(measured),
        "value": value,
        "status": status,
        "note": note,
        "profile": prof,
        "seeds": seeds if isinstance(seeds, str) else list(seeds),
        "experiment": experiment,
        "fingerprint": fingerprint_of(*produced_by),
        "rule_fingerprint": rule_fingerprint(*rule_code) if rule_code else None,
        "commit": git_commit() or "unknown",
        "config": json.loads(config_json(config)) if config is not None else {"profile": prof},
        "machine": machine if machine is not None else machine_description(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    if recorded:
        if not experiment:
            raise ValueError("a recorded claim needs experiment= (it is written under results/<experiment>/)")
        return atomic_write_text(results_root() / experiment / "claims" / f"{claim_id}.json",
                                 json.dumps(rec, indent=1, default=float))
    text = json.dumps(rec, indent=1, default=float)
    path = atomic_write_text(live_dir(prof) / f"{claim_id}.json", text)
    if prof in recording_profiles():
        atomic_write_text(recorded_dir(prof) / f"{claim_id}.json", text)
    if os.environ.get(LOG_ENV):
        with open(os.environ[LOG_ENV], "a") as log:
            log.write(claim_id + "\n")
    return path


def read_records(folder: Path) -> dict[str, dict]:
    """The records ``<folder>/<id>.json`` by id (files that are not claim records are skipped)."""
    out = {}
    for f in sorted(Path(folder).glob("*.json")):
        try:
            rec = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(rec, dict) and "id" in rec and "status" in rec:
            rec["_path"] = str(f)
            out[rec["id"]] = rec
    return out
