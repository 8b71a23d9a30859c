"""Recompute every chapter's claims without building the book: ``python -m bkediff_minimal claims``.

``python -m bkediff_minimal claims --profile ci|book [--record] [--jobs N] [--chapters STEM ...]`` executes the
chapters that measure a claim as notebooks (jupytext reads each MyST chapter, a fresh ``python3`` kernel runs it
headless, `experiments.chapter.execute_chapter`; no HTML), in book order, in the given profile, on the usual
artifact cache (so a run after a book build is quick). Every chapter writes its records to
``_artifacts/claims/<profile>/``; with ``--record`` they are also written to ``results/claims/<profile>/``
(``BKEDIFF_RECORD_CLAIMS``, see `claims.records`), together with ``provenance.json`` (profile, commit, machine, wall
time and claim ids per chapter). After a complete ``--record`` run, records of ids that no chapter wrote any more
are removed.

``python -m bkediff_minimal claims --recorded pusht`` re-derives the recorded PushT study's claims from its
recorded files with today's rules (`pusht.study_report.rederive_recorded_claims`).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from ..claims.records import LOG_ENV, RECORD_ENV, live_dir, load_claims, read_records, recorded_dir
from ..experiments.artifacts import atomic_write_text
from ..experiments.chapter import book_chapters, execute_chapter
from ..experiments.config import PROFILES, current_profile
from ..experiments.machine import describe, machine_description
from ..experiments.recorded import git_commit
from ..pusht.study_record import rederive_recorded_claims
from ..report import CHAPTER_OF

PROVENANCE = "provenance.json"


def claim_chapters() -> list[str]:
    """Stems of the chapters that record a claim, in book order (`report.CHAPTER_OF`)."""

    measuring = set(CHAPTER_OF.values())
    return [c for c in book_chapters() if c in measuring]


# Chapters that read other chapters' claim records (the composite score of chapter 23 takes the forecasting and
# bottleneck chapters' M4, M5, M6, M10): they run after those.
READS_RECORDS_OF = {"23_hj_dispatch": ("21_wip_forecasting", "22_bottleneck_detection")}


def _print(msg: str) -> None:
    print(msg, flush=True)


def run_chapter(stem: str, profile: str, env: dict, timeout: int = 3600) -> dict:
    """Execute one chapter headless in `profile`; returns {'wall_s', 'claims' (ids it recorded), 'finished'} and
    'error' if a cell failed."""

    t0 = time.time()
    entry: dict = {}
    with tempfile.TemporaryDirectory(prefix="bkediff_claims_") as tmp:
        log = Path(tmp) / "ids.txt"
        log.touch()
        try:
            res = execute_chapter(stem, profile, env={**env, LOG_ENV: str(log)}, timeout=timeout)
            entry["wall_s"] = round(res["seconds"], 1)
        except Exception as e:  # noqa: BLE001 - a failing chapter is reported, the others still run
            entry["wall_s"] = round(time.time() - t0, 1)
            msg = str(e).strip().splitlines()
            entry["error"] = f"{type(e).__name__}: {msg[-1][:300] if msg else ''}"
        entry["claims"] = sorted(set(log.read_text().split()))
    entry["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    return entry


def run_chapters(profile: str, chapters: list[str] | None = None, record: bool = False, timeout: int = 3600,
                 jobs: int = 1, log=_print) -> dict:
    """Execute `chapters` (default: every chapter with a claim) in `profile`, `jobs` at a time (a chapter that
    reads others' records after them); returns ``{"chapters": {stem: {"wall_s", "claims", "error"}}, "ok",
    "wall_s"}`` and, with `record`, writes ``results/claims/<profile>/`` and its provenance."""

    if profile not in PROFILES:
        raise ValueError(f"profile={profile!r} is not a profile; expected one of {', '.join(PROFILES)}")
    if jobs < 1 or timeout < 1:
        raise ValueError(f"jobs={jobs!r} and timeout={timeout!r} must be >= 1")
    every = claim_chapters()
    chapters = every if chapters is None else list(chapters)
    unknown = [c for c in chapters if c not in every]
    if unknown:
        raise ValueError(f"chapters {unknown} record no claim; expected some of {', '.join(every)}")
    env = {RECORD_ENV: profile if record else "", "BKEDIFF_PROGRESS": os.environ.get("BKEDIFF_PROGRESS", "0"),
           "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1"),
           "MPLBACKEND": os.environ.get("MPLBACKEND", "agg")}  # no figure is rendered: nothing shows them
    if jobs > 1:  # chapters side by side: one thread each
        env.setdefault("OMP_NUM_THREADS", os.environ.get("OMP_NUM_THREADS", "1"))
    t_start = time.time()
    out: dict = {"profile": profile, "chapters": {}, "ok": True}

    def done(stem: str, entry: dict) -> None:
        out["chapters"][stem] = entry
        out["ok"] &= "error" not in entry
        log(f"{stem} ({profile}): {entry['wall_s']:.0f} s, claims {', '.join(entry['claims']) or 'none'}"
            + (f"; FAILED: {entry['error']}" if "error" in entry else ""))

    later = [c for c in chapters if any(d in chapters for d in READS_RECORDS_OF.get(c, ()))]
    first = [c for c in chapters if c not in later]
    for wave in (first, later):
        if jobs == 1 or len(wave) == 1:
            for stem in wave:
                log(f"{stem} ({profile}) ...")
                done(stem, run_chapter(stem, profile, env, timeout))
        else:
            from concurrent.futures import ProcessPoolExecutor

            log(f"{len(wave)} chapters ({profile}), {jobs} at a time ...")
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                futures = {stem: pool.submit(run_chapter, stem, profile, env, timeout) for stem in wave}
                for stem in wave:
                    done(stem, futures[stem].result())
    out["chapters"] = {c: out["chapters"][c] for c in chapters}
    out["wall_s"] = round(time.time() - t_start, 1)
    if record:
        folder = recorded_dir(profile)
        folder.mkdir(parents=True, exist_ok=True)
        written = {i for e in out["chapters"].values() for i in e["claims"]}
        if out["ok"] and chapters == every:  # a complete run: what no chapter wrote any more is gone
            for rid, rec in read_records(folder).items():
                if rid not in written:
                    Path(rec["_path"]).unlink()
        command = (f"python -m bkediff_minimal claims --profile {profile} --record"
                   + (f" --jobs {jobs}" if jobs > 1 else "")
                   + ("" if chapters == every else " --chapters " + " ".join(chapters)))
        write_run_provenance(profile, out["chapters"], command, out["wall_s"], jobs, ok=out["ok"])
        out["recorded_to"] = str(folder)
    return out


def write_run_provenance(profile: str, chapters: dict, command: str, wall_s: float, jobs: int, ok: bool) -> Path:
    """Write ``results/claims/<profile>/provenance.json`` for a run that recorded `chapters` ({stem: {"wall_s" or
    "seconds", "claims", "error"?}}): the run's command, commit, machine and wall time, and per chapter when, at
    which commit and on which machine its records were written. Chapters this run did not execute keep their
    entries from the run that did (their records are that run's)."""

    folder = recorded_dir(profile)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / PROVENANCE
    try:
        prev = json.loads(path.read_text()) if path.exists() else {}
    except ValueError:
        prev = {}
    commit, machine = git_commit() or "unknown", machine_description()
    entries = dict(prev.get("chapters", {}))
    for stem, e in chapters.items():
        entries[stem] = {"wall_s": e.get("wall_s", e.get("seconds")), "claims": e.get("claims", []),
                         "finished": e.get("finished", time.strftime("%Y-%m-%dT%H:%M:%S")), "commit": commit,
                         "machine": describe(machine), **({"error": e["error"]} if "error" in e else {})}
    every = claim_chapters()
    prov = {"profile": profile, "command": command, "commit": commit, "machine": machine,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "wall_s": wall_s, "jobs": jobs,
            "executed": sorted(chapters),
            "complete": ok and all(c in entries and "error" not in entries[c] for c in every),
            "chapters": {c: entries[c] for c in every if c in entries}}
    atomic_write_text(path, json.dumps(prov, indent=1) + "\n")
    return path


def summary(profile: str, ids=None) -> str:
    """One line per claim record of `profile` written on this machine: id, status, measured (shortened)."""

    recs = read_records(live_dir(profile))
    lines = []
    for c in load_claims():
        if c.id in recs and (ids is None or c.id in ids):
            r = recs[c.id]
            m = r["measured"] if len(r["measured"]) <= 110 else r["measured"][:107] + "..."
            lines.append(f"{c.id:>4}  {r['status']:<25} {m}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ command
def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=None, choices=("ci", "book", "full", "paper"),
                   help="profile to run the chapters in (default: BKEDIFF_PROFILE, else book)")
    p.add_argument("--record", action="store_true",
                   help="also write the records to results/claims/<profile>/ with provenance.json")
    p.add_argument("--chapters", nargs="+", metavar="STEM", help="only these chapters (default: all with claims)")
    p.add_argument("--jobs", type=int, default=1, help="chapters run side by side (default 1; 2 on two cores)")
    p.add_argument("--timeout", type=int, default=3600, help="seconds per cell (default 3600)")
    p.add_argument("--recorded", metavar="EXPERIMENT", choices=("pusht", "pusht_vision"),
                   help="instead: re-derive the claims of a recorded experiment from its recorded files")


def _run(args: argparse.Namespace) -> int:
    if args.recorded:

        ids = rederive_recorded_claims(args.recorded)
        print(f"re-derived {len(ids)} claims of results/{args.recorded}/claims/: {', '.join(ids)}")
        return 0

    profile = args.profile or current_profile()
    res = run_chapters(profile, args.chapters, record=args.record, timeout=args.timeout, jobs=args.jobs)
    ids = {i for e in res["chapters"].values() for i in e["claims"]}
    print(summary(profile, ids))
    print(f"{len(ids)} claims from {len(res['chapters'])} chapters in {res['wall_s']:.0f} s (profile {profile})"
          + (f"; recorded to {res['recorded_to']}" if "recorded_to" in res else ""))
    if not res["ok"]:
        failed = [c for c, e in res["chapters"].items() if "error" in e]
        print(f"failed chapters: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
