"""The reproduction report: every claim of the paper, what this project measured, and a status.

The claims are those of ``claims.md`` (shipped as ``bkediff_minimal/data/claims.md``). An experiment calls
`record` with the value it measured; the record is a small JSON file:

* live runs (any profile) go to ``_artifacts/claims/<profile>/<id>.json``;
* recorded runs (``recorded=True``, the ``full`` runs of docs/DESIGN.md) go to
  ``results/<experiment>/claims/<id>.json`` and are committed.

Each live record carries the fingerprint of the code that produced it (`experiments.provenance`: by default every
project module the process had imported when it recorded, hashed by meaning, and the data files they name);
`claims_table` marks it *stale* when one of them has changed since. A recorded claim takes the standing of its
experiment (`experiments.recorded.status`: current, verified by the experiment's canary, or stale). Where a claim
has both, the recorded one is shown and the live value of the profile is added to its note. ``python -m bkediff_minimal report`` prints the table; the report chapter
renders it.
"""
from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from .errors import check_choice
from .experiments.artifacts import atomic_write_text, warn
from .experiments.config import PROFILES, current_profile
from .experiments.provenance import changed_modules, current_tree, fingerprint_of, loaded_project_modules
from .experiments.recorded import git_commit
from .paths import artifact_root, package_data, results_root

STATUSES = ("reproduced", "partly", "not reproduced", "ill-defined in the paper")

# Which chapter measures each claim (shown while a claim has no record yet).
CHAPTER_OF = {
    **{c: "02_mercer_spectra" for c in ("T1", "T3", "T4", "T5", "P14", "M1")},
    "T2": "03_ou_modes",
    "T6": "01_gaussian_measures",
    "T7": "04_substitutions",
    "T8": "05_kolmogorov_residual",
    **{f"P{i}": "11_pusht_training" for i in (1, 8, 9, 10, 11, 13, 15)},
    **{f"P{i}": "12_pusht_residual" for i in (2, 3, 4, 5, 6, 7, 12, 16)},
    **{c: "21_wip_forecasting" for c in ("M2", "M3", "M4", "M5")},
    **{c: "22_bottleneck_detection" for c in ("M6", "M7", "M8", "M9", "M10")},
    "M16": "20_conwip_line",
    **{c: "23_hj_dispatch" for c in ("M11", "M12", "M13", "M14", "M15")},
}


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


def record(
    claim_id: str,
    measured: str,
    *,
    status: str,
    note: str = "",
    value: float | list | dict | None = None,
    seeds: Iterable[int] | str = (),
    produced_by: Iterable[Any] = (),
    experiment: str = "",
    profile: str | None = None,
    recorded: bool = False,
) -> Path:
    """Write what an experiment measured for `claim_id`.

    `measured` is the human-readable measured value (same metric as the paper's); `value` the raw number(s);
    `status` one of `STATUSES`; `note` one or two sentences on why it differs where it does. The record's
    fingerprint covers `produced_by` (functions, modules) or, by default, every project module imported so far
    (what a chapter has run). ``recorded=True`` writes under ``results/<experiment>/``.
    """
    claim(claim_id)  # validates the id
    if status not in STATUSES:
        raise ValueError(f"status={status!r}; expected one of {STATUSES}")
    prof = current_profile() if profile is None else profile
    produced_by = list(produced_by) or loaded_project_modules()
    fp = fingerprint_of(*produced_by)
    rec = {
        "id": claim_id,
        "measured": str(measured),
        "value": value,
        "status": status,
        "note": note,
        "profile": prof,
        "seeds": seeds if isinstance(seeds, str) else list(seeds),
        "experiment": experiment,
        "fingerprint": fp,
        "commit": git_commit() or "unknown",
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    if recorded:
        if not experiment:
            raise ValueError("a recorded claim needs experiment= (it is written under results/<experiment>/)")
        folder = results_root() / experiment / "claims"
    else:
        folder = artifact_root() / "claims" / prof
    return atomic_write_text(folder / f"{claim_id}.json", json.dumps(rec, indent=1, default=float))


def _read_record(f: Path) -> dict | None:
    """A claim record as plain data (never imported or evaluated), or None with a one-line warning if unreadable."""
    try:
        rec = json.loads(f.read_text())
        if not (isinstance(rec, dict) and isinstance(rec.get("id"), str) and isinstance(rec.get("experiment", ""), str)
                and isinstance(rec.get("fingerprint") or {}, dict)):
            raise ValueError("not a claim record")
        return rec
    except (OSError, ValueError) as e:
        warn(f"claim record {f} is unreadable ({str(e)[:80]}); skipped")
        return None


def _records(profile: str) -> dict[str, dict]:
    """Per id, the recorded record (results/) and the live one of `profile` (_artifacts/), where they exist."""
    out: dict[str, dict] = {}
    for f in sorted(results_root().glob("*/claims/*.json")):
        rec = _read_record(f)
        if rec is None:
            continue
        rec["_recorded"] = True
        out.setdefault(rec["id"], {})["recorded"] = rec
    live = artifact_root() / "claims" / profile
    for f in sorted(live.glob("*.json")):
        rec = _read_record(f)
        if rec is not None:
            out.setdefault(rec["id"], {})["live"] = rec
    return out


def staleness(rec: dict) -> str:
    """'' when `rec` still belongs to today's code; otherwise a short reason ('stale: ...')."""
    if rec.get("_recorded") and rec.get("experiment"):
        from .experiments.canary import RECORDED
        from .experiments.recorded import status

        if rec["experiment"] in RECORDED:
            st = status(rec["experiment"])
            return "" if st["status"] in ("current", "verified", "verified (within 1e-5)") else f"{st['status']}: " \
                f"{st['detail']}"
    fp = rec.get("fingerprint")
    if not fp:
        return "stale: recorded without a fingerprint"
    changed = changed_modules(fp, current_tree().rehash(fp))
    return f"stale: {', '.join(changed[:3])}{' ...' if len(changed) > 3 else ''} changed" if changed else ""


def claims_table(profile: str | None = None) -> list[dict]:
    """One row per claim id: claim, paper value, measured value, profile and seeds, status, note, chapter."""
    prof = current_profile() if profile is None else check_choice("profile", profile, PROFILES)
    recs = _records(prof)
    rows = []
    for c in load_claims():
        r = recs.get(c.id, {})
        chosen = r.get("recorded") or r.get("live")
        row = {"id": c.id, "claim": c.claim, "paper": c.paper_value, "chapter": CHAPTER_OF.get(c.id, "")}
        if chosen is None:
            row.update(measured="—", run="—", status="not yet measured",
                       note=f"to be measured in chapter {CHAPTER_OF.get(c.id, '?')}")
        else:
            seeds = chosen["seeds"]
            seeds = seeds if isinstance(seeds, str) else ",".join(map(str, seeds)) or "—"
            kind = "recorded" if chosen.get("_recorded") else "live"
            run = f"{chosen['profile']} ({kind}), seeds {seeds}"
            note = chosen["note"]
            if chosen is r.get("recorded") and "live" in r:
                note += f" [live {prof}: {r['live']['measured']}]"
            stale = staleness(chosen)
            status = chosen["status"] + (f" ({stale})" if stale else "")
            row.update(measured=chosen["measured"], run=run, status=status, note=note)
        rows.append(row)
    return rows


def render_markdown(profile: str | None = None) -> str:
    """The claims table as a Markdown table."""
    cols = ["id", "claim", "paper", "measured", "run", "status", "note"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in claims_table(profile):
        lines.append("| " + " | ".join(str(row[c]).replace("|", "\\|") for c in cols) + " |")
    return "\n".join(lines)


def render_text(profile: str | None = None) -> str:
    """Plain-text report for the terminal."""
    out = []
    for row in claims_table(profile):
        out.append(f"{row['id']:>4}  {row['status']:<26} measured: {row['measured']}  (paper: {row['paper']})")
        out.append(f"      {row['claim']}")
        out.append(f"      run: {row['run']}; {row['note']}")
    return "\n".join(out)
