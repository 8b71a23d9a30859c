"""The reproduction report: every claim of the paper, what this project measured, a status, and its standing.

The claims are those of ``claims.md`` (shipped as ``bkediff_minimal/data/claims.md``). The status of each is
decided by the claim's rule (`bkediff_minimal.claims`); `record` writes a record (`claims.records.write_record`).
Three kinds of record can answer a claim:

* **recorded experiment** (``results/<experiment>/claims/<id>.json``): the ``full`` PushT study, written by its
  command; it takes the standing of its experiment (`experiments.recorded.status`: current, verified by the
  experiment's canary, or stale) and goes stale as well when the claim rule changed since (re-derive with
  ``python -m bkediff_minimal claims --recorded pusht``);
* **recorded book run** (``results/claims/book/<id>.json``): the chapters run in the ``book`` profile by
  ``python -m bkediff_minimal claims --profile book --record`` (or ``make book``), committed, so that a clone
  answers every claim before any build;
* **live** (``_artifacts/claims/<profile>/<id>.json``): what this machine's own chapter runs wrote.

`claims_table` shows, per id, the recorded experiment where there is one, else the recorded book run, else the
live record of the requested profile (a live ``book`` record also replaces a recorded one that has gone stale).
A live value of the requested profile that differs from the one shown is added to the note. A chapter record is
*stale* when a module of its fingerprint or the claim's rule changed since; the row names them.
``python -m bkediff_minimal report`` prints the table; the report chapter renders it.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

from .claims.records import (  # noqa: F401 (re-exported: the report's public names)
    RECORDED_PROFILE,
    STATUSES,
    TIMING_CLAIMS,
    Claim,
    claim,
    live_dir,
    load_claims,
    recorded_dir,
    write_record,
)
from .errors import check_choice
from .experiments.artifacts import warn
from .experiments.canary import OK_STATUSES, RECORDED
from .experiments.config import PROFILES, current_profile
from .experiments.machine import describe, machine_description
from .experiments.provenance import changed_modules, current_tree
from .experiments.recorded import status as experiment_status
from .paths import results_root

#: Which chapter measures each claim (shown while a claim has no record yet).
#:
#: :meta hide-value:
CHAPTER_OF = {
    **{c: "02_mercer_spectra" for c in ("T1", "T3", "T4", "T5", "P14", "M1")},
    "T2": "03_ou_modes",
    "T6": "01_gaussian_measures",
    "T7": "06_resolution",
    "T8": "05_kolmogorov_residual",
    **{f"P{i}": "11_pusht_training" for i in (1, 8, 9, 10, 11, 13, 15)},
    **{f"P{i}": "12_pusht_residual" for i in (2, 3, 4, 5, 6, 7, 12, 16)},
    **{c: "21_wip_forecasting" for c in ("M2", "M3", "M4", "M5")},
    **{c: "22_bottleneck_detection" for c in ("M6", "M7", "M8", "M9", "M10")},
    "M16": "20_conwip_line",
    **{c: "23_hj_dispatch" for c in ("M11", "M12", "M13", "M14", "M15")},
}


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
    that measures (what a chapter has run). ``recorded=True`` writes under ``results/<experiment>/``. Chapters
    record through their claim's rule instead (`bkediff_minimal.claims.record`), which also fingerprints the rule.
    """
    return write_record(claim_id, measured, status=status, note=note, value=value, seeds=seeds,
                        produced_by=produced_by, experiment=experiment, profile=profile, recorded=recorded)


UNREADABLE = "unreadable record"  # the status of a row whose record file cannot be read (the report exits 1)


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
    """Per id, the records that can answer it: 'experiment' (``results/<experiment>/claims/``), 'book' (the
    recorded book run, ``results/claims/book/``), 'recorded_profile' (``results/claims/<profile>/`` for another
    requested profile) and 'live' (``_artifacts/claims/<profile>/``), where they exist."""
    out: dict[str, dict] = {}

    def read(folder: Path, kind: str, **mark) -> None:
        for f in sorted(folder.glob("*.json")):
            if f.name == "provenance.json":  # the recorded run's provenance, beside its records
                continue
            rec = _read_record(f)
            if rec is not None:
                rec.update(mark, _path=str(f))
                # a study of image observations (the vision study) answers beside the state study, not over it
                image = kind == "experiment" and (rec.get("config") or {}).get("obs") == "image"
                out.setdefault(rec["id"], {})["image" if image else kind] = rec
            else:  # never shown as another record of the same id: the row says the file is unreadable
                out.setdefault(f.stem, {}).setdefault("unreadable", []).append(str(f))

    root = results_root()
    for exp in sorted(p for p in root.glob("*/claims") if p.is_dir() and p.parent.name != "claims"):
        read(exp, "experiment", _recorded=True, _source=f"results/{exp.parent.name}")
    read(recorded_dir(RECORDED_PROFILE), "book", _recorded_run=True, _source=f"results/claims/{RECORDED_PROFILE}")
    if profile != RECORDED_PROFILE:
        read(recorded_dir(profile), "recorded_profile", _recorded_run=True, _source=f"results/claims/{profile}")
    read(live_dir(profile), "live", _source=f"_artifacts/claims/{profile}")
    return out


_MODULE_HASHES: dict = {}  # (module, file mtime, size) -> meaning hash: a report checks many records, one hash each


def _rehash(fp: dict) -> dict:
    """`SourceTree.rehash`, with each module's meaning hash computed once per version of its file."""
    tree = current_tree()
    mods = {}
    for m in fp.get("modules", {}):
        f = tree.module_file(m)
        if f is None:
            mods[m] = "gone"
            continue
        st = f.stat()
        key = (m, st.st_mtime_ns, st.st_size)
        if key not in _MODULE_HASHES:
            _MODULE_HASHES[key] = tree.module_hash(m)
        mods[m] = _MODULE_HASHES[key]
    data = {d: tree.file_hash(tree.root / d) if (tree.root / d).is_file() else "gone" for d in fp.get("data", {})}
    return {"modules": mods, "data": data}


def _changed(fp: dict | None) -> list[str]:
    return changed_modules(fp, _rehash(fp)) if fp else []


def _names(changed: list[str]) -> str:
    return ", ".join(changed[:3]) + (" ..." if len(changed) > 3 else "")


def standing(rec: dict, experiments: dict | None = None) -> str:
    """The record's standing against today's code: 'current', 'verified (...)' (a recorded experiment whose
    canary reproduces), or 'stale: ...' naming what changed (modules of its fingerprint, the claim's rule, or
    the experiment's failing canary stage). `experiments` memoizes the experiments' standing across records."""
    if rec.get("_recorded") and rec.get("experiment"):
        if rec["experiment"] in RECORDED:
            memo = {} if experiments is None else experiments
            if rec["experiment"] not in memo:
                memo[rec["experiment"]] = experiment_status(rec["experiment"])
            st = memo[rec["experiment"]]
            if st["status"] not in OK_STATUSES:
                return f"stale: {st['detail']}" if st["status"] == "stale" else f"stale: {st['status']}: {st['detail']}"
            rule = _changed(rec.get("rule_fingerprint"))
            if rule:
                return (f"stale: the claim rule changed ({_names(rule)}); re-derive with python -m "
                        f"bkediff_minimal claims --recorded {rec['experiment']}")
            if rec.get("fingerprint") is None and rec.get("rule_fingerprint") is None:
                return "stale: recorded without a rule fingerprint; re-derive with python -m bkediff_minimal " \
                       f"claims --recorded {rec['experiment']}"
            return "current" if st["status"] == "current" else f"{st['status']} (canary of {rec['experiment']})"
    fp = rec.get("fingerprint")
    if not fp:
        return "stale: recorded without a fingerprint"
    changed = sorted(set(_changed(fp)) | set(_changed(rec.get("rule_fingerprint"))))
    if changed:
        return f"stale: {_names(changed)} changed"
    exp = rec.get("experiment")
    if exp in RECORDED:  # a chapter's record of numbers it read from a recorded experiment: that one's standing
        memo = {} if experiments is None else experiments
        if exp not in memo:
            memo[exp] = experiment_status(exp)
        st = memo[exp]
        if st["status"] not in OK_STATUSES:
            return f"stale: reads results/{exp}, which is {st['status']}: {st['detail']}"
        return "current" if st["status"] == "current" else f"{st['status']} (canary of {exp}, which it reads)"
    return "current"


def staleness(rec: dict, experiments: dict | None = None) -> str:
    """'' when `rec` still belongs to today's code; otherwise a short reason ('stale: ...'); see `standing`."""
    s = standing(rec, experiments)
    return s if s.startswith("stale") else ""


def _seeds_text(seeds) -> str:
    return seeds if isinstance(seeds, str) else ",".join(map(str, seeds)) or "—"


def _choose(r: dict, experiments: dict) -> dict | None:
    """The record shown for one id (see the module docstring)."""
    if "experiment" in r:
        return r["experiment"]
    recorded = r.get("book") or r.get("recorded_profile")
    live = r.get("live")
    if recorded is not None and live is not None and live.get("profile") == recorded.get("profile") \
            and staleness(recorded, experiments) and not staleness(live, experiments):
        return live
    return recorded or live


def claims_table(profile: str | None = None) -> list[dict]:
    """One row per claim id: claim, paper value, measured value, run (profile, source, seeds, commit, standing),
    status (with the staleness reason, if any), note, chapter; and the same parts as separate keys: 'decided'
    (the status alone), 'profile', 'seeds', 'source' (where the record lives), 'standing', 'commit', 'time'."""
    prof = current_profile() if profile is None else check_choice("profile", profile, PROFILES)
    recs = _records(prof)
    experiments: dict = {}  # each recorded experiment's standing, checked once
    rows = []
    for c in load_claims():
        r = recs.get(c.id, {})
        chosen = _choose(r, experiments)
        row = {"id": c.id, "claim": c.claim, "paper": c.paper_value, "chapter": CHAPTER_OF.get(c.id, "")}
        if r.get("unreadable"):
            files = ", ".join(r["unreadable"])
            row.update(measured="—", run="—", status=UNREADABLE, decided=UNREADABLE, profile="—", seeds="—",
                       note=f"{files}: not a readable claim record; restore it from git or re-run chapter "
                            f"{CHAPTER_OF.get(c.id, '?')}", source=files, standing="—", commit="—", time="—",
                       machine="—")
        elif chosen is None:
            row.update(measured="—", run="—", status="not yet measured", decided="not yet measured",
                       note=f"to be measured in chapter {CHAPTER_OF.get(c.id, '?')}", profile="—", seeds="—",
                       source="—", standing="—", commit="—", time="—", machine="—")
        else:
            seeds = _seeds_text(chosen.get("seeds", ()))
            kind = "recorded" if chosen.get("_recorded") or chosen.get("_recorded_run") else "live"
            stand = standing(chosen, experiments)
            run = (f"{chosen['profile']} ({kind}), seeds {seeds}; {chosen['_source']} at commit "
                   f"{chosen.get('commit', '?')}; {stand}")
            note = chosen["note"]
            live = r.get("live")
            machine = describe(chosen.get("machine"))
            if c.section == "PushT":  # which PushT: every policy so far reads the state; the paper's read images
                obs = (chosen.get("config") or {}).get("obs", "state")
                run += f"; {obs} observations" + (" (the paper's PushT policies read images)" if obs == "state" else "")
            if c.id in TIMING_CLAIMS:  # a time: say whose, and put this machine's beside it
                run += f"; timed on {machine}"
                here = describe(machine_description())
                if live is not None and live is not chosen:
                    note += f" [this machine ({here}), live {prof}: {live['measured']}]"
                else:
                    note += f" [this machine: {here}; run the chapter to time it here]"
            elif live is not None and live is not chosen and live["measured"] != chosen["measured"]:
                note += f" [live {prof}: {live['measured']}]"
            stale = stand if stand.startswith("stale") else ""
            status = chosen["status"] + (f" ({stale})" if stale else "")
            row.update(measured=chosen["measured"], run=run, status=status, note=note, decided=chosen["status"],
                       profile=chosen["profile"], seeds=seeds, source=chosen["_source"], standing=stand,
                       commit=chosen.get("commit", "?"), time=chosen.get("time", "?"), machine=machine)
        row["images"] = _image_cell(r.get("image"), experiments) if c.section == "PushT" else ""
        rows.append(row)
    return rows


def _image_cell(rec: dict | None, experiments: dict) -> str:
    """What the vision study (image observations, the paper's PushT setting) says of a PushT claim: its status and
    measured value, its standing and where it comes from; '—' where it answers nothing (yet)."""
    if rec is None:
        return "—"
    stand = standing(rec, experiments)
    stale = f" ({stand})" if stand.startswith("stale") else ""
    return (f"{rec['status']}{stale}: {rec['measured']} [{rec['_source']}, {rec['profile']}, seeds "
            f"{_seeds_text(rec.get('seeds', ()))}, commit {rec.get('commit', '?')}; {describe(rec.get('machine'))}]")


def render_markdown(profile: str | None = None, rows: list[dict] | None = None) -> str:
    """The claims table (`rows`, default `claims_table(profile)`) as a Markdown table: a PushT row has the state
    study's answer and, in the column 'images', the vision study's."""
    cols = ["id", "claim", "paper", "measured", "run", "status", "images", "note"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in claims_table(profile) if rows is None else rows:
        lines.append("| " + " | ".join(str(row[c]).replace("|", "\\|") for c in cols) + " |")
    return "\n".join(lines)


def render_text(profile: str | None = None, rows: list[dict] | None = None) -> str:
    """Plain-text report for the terminal (`rows`, default `claims_table(profile)`)."""
    out = []
    for row in claims_table(profile) if rows is None else rows:
        out.append(f"{row['id']:>4}  {row['status']:<26} measured: {row['measured']}  (paper: {row['paper']})")
        out.append(f"      {row['claim']}")
        out.append(f"      run: {row['run']}; {row['note']}")
        if row.get("images"):
            out.append(f"      images (vision study): {row['images']}")
    return "\n".join(out)
