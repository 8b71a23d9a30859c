"""Executing the book's chapters before Sphinx renders them: two at a time, and only what changed.

``make book`` runs ``python -m bkediff_minimal execute --profile book --jobs 2`` and then ``jupyter-book build``
with ``BKEDIFF_BOOK_CACHE`` pointing at the execution cache this module fills. Two things make that faster than
Jupyter Book executing every chapter itself, one after the other:

* **Both cores.** Chapters run `jobs` at a time, each in its own kernel (`experiments.chapter.execute_chapter`,
  one torch thread each); a chapter that takes both slots first, then the longest (times from
  ``results/chapter_times.json``), and a chapter that reads what others record (`READS`) starts after them. A
  chapter holding both slots gives one back when its parallel part ends (`experiments.chapter.cores_in_use`), so
  the next chapter starts beside the rest of it.
* **Nothing twice.** An executed chapter is stored in the Jupyter cache that MyST-NB reads (jupyter-cache, keyed on
  the code cells' source) together with this module's *execution key*: the chapter's text, the profile, the import
  closure of the library modules its code cells import (hashed by meaning, `experiments.provenance`), the recorded
  results it may read, and the pinned requirements. Jupyter Book's own cache keys on the cells alone, so a library
  change would leave stale outputs; here a chapter runs again exactly when its key changes, and a rebuild with
  nothing changed executes nothing. The Sphinx extension (`web.sphinx_book`) switches MyST-NB to that cache when
  ``BKEDIFF_BOOK_CACHE`` is set; without it ``_config.yml``'s ``force`` re-executes every chapter, as before.
"""
from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import sys
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, Callable

from ..claims.records import LOG_ENV, recording_profiles
from ..errors import UserError, check_int, check_output_path
from ..experiments.chapter import CORES_ENV, book_chapters, chapter_path, execute_chapter, load_times
from ..experiments.config import PROFILES
from ..experiments.provenance import current_tree, file_sha256
from ..paths import repo_root, results_root
from .claims_run import write_run_provenance

CACHE_ENV = "BKEDIFF_BOOK_CACHE"
KEY_FIELD = "bkediff_execution_key"
# A chapter that reads what other chapters record while they run starts after them (reading their artifacts
# instead is safe at any time: the artifact cache's locks make a reader wait for the writer).
READS = {
    "23_hj_dispatch": ("21_wip_forecasting", "22_bottleneck_detection"),
    "12_pusht_residual": ("11_pusht_training",),  # its residuals are of chapter 11's live policies
}
# Chapters that run several processes themselves take that many of the `jobs` slots: chapter 11 trains its two
# live policies side by side, one core each, so nothing else runs beside them (a third process would slow the
# training, whose samples per second the chapter reports); when they are done it says so
# (`experiments.chapter.cores_in_use`) and the next chapter starts beside the rest of it.
SLOTS = {"11_pusht_training": 2}
LAST = "90_report"  # renders every chapter's claim records: after all of them
# results/ parts a chapter does not read as input: the claim records the chapters themselves write while they run
# (the report chapter reads them, and it runs after every chapter that writes them)
_WRITTEN_BY_CHAPTERS = ("claims",)


def default_cache_dir(profile: str) -> Path:
    """``_build/.jupyter_cache/<profile>``: one execution cache per profile."""
    return repo_root() / "_build" / ".jupyter_cache" / profile


# ------------------------------------------------------------------------------------------------ reading
def _md_config():
    """MyST's parser configuration as Jupyter Book builds it from ``_config.yml`` (the extensions matter to how
    code cells are read, hence to the cache key MyST-NB computes)."""
    import yaml
    from myst_parser.config.main import MdParserConfig

    cfg = yaml.safe_load((repo_root() / "_config.yml").read_text()) or {}
    return MdParserConfig(enable_extensions=set((cfg.get("parse") or {}).get("myst_enable_extensions", [])))


def read_as_mystnb(path: str | os.PathLike):
    """The chapter as MyST-NB reads it during the build (so the cached notebook matches what it looks up)."""
    from myst_nb.core.read import read_myst_markdown_notebook

    path = Path(path)
    return read_myst_markdown_notebook(path.read_text(), config=_md_config(), add_source_map=True, path=str(path))


def _imported_modules(nb) -> list[str]:
    """Library modules the chapter's code cells import (a cell that is not plain Python is skipped)."""
    tree, found = current_tree(), set()
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        try:
            parsed = ast.parse(cell.source)
        except SyntaxError:
            continue
        for node in ast.walk(parsed):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names += [f"{node.module}.{a.name}" for a in node.names]
            found.update(n for n in names if tree.module_file(n) is not None)
    return sorted(found)


@functools.lru_cache(maxsize=None)
def _file_hash(path: str, mtime_ns: int, size: int) -> str:
    return file_sha256(path)


def _results_hash(include_written: bool) -> str:
    """Content hash of the recorded results a chapter may read (``results/``, by default without the records
    the chapters write themselves)."""
    root = results_root()
    h = hashlib.sha256()
    if root.is_dir():
        for p in sorted(root.rglob("*")):
            rel = p.relative_to(root)
            if not p.is_file() or (not include_written and rel.parts[0] in _WRITTEN_BY_CHAPTERS):
                continue
            st = p.stat()
            h.update(f"{rel} {_file_hash(str(p), st.st_mtime_ns, st.st_size)}\n".encode())
    return h.hexdigest()[:16]


def _library_hash(roots: list[str]) -> str:
    """Meaning hashes of the import closure of `roots` and content hashes of the package data it names, combined
    (as `experiments.provenance.SourceTree.fingerprint`, with each module hashed once per process)."""
    tree = current_tree()
    mods = tree.closure(roots)
    h = hashlib.sha256()
    for m in mods:
        f = tree.module_file(m)
        st = f.stat()
        h.update(f"m {m} {_module_hash(m, str(f), st.st_mtime_ns, st.st_size)}\n".encode())
    for p in tree.data_files(mods):
        st = p.stat()
        h.update(f"d {p.relative_to(tree.root)} {_file_hash(str(p), st.st_mtime_ns, st.st_size)}\n".encode())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def _module_hash(name: str, path: str, mtime_ns: int, size: int) -> str:
    return current_tree().module_hash(name)


def execution_key(stem: str, profile: str, nb=None) -> dict[str, str]:
    """What a chapter's outputs depend on, part by part, and one combined ``key`` over the parts."""
    path = chapter_path(stem)
    nb = read_as_mystnb(path) if nb is None else nb
    parts = {
        "chapter": file_sha256(path),
        "profile": profile,
        "library": _library_hash(_imported_modules(nb)),
        "results": _results_hash(include_written=stem == LAST),
        "requirements": file_sha256(repo_root() / "requirements.txt"),
    }
    parts["key"] = hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]
    return parts


# ------------------------------------------------------------------------------------------------ the cache
def cached_key(cache, nb) -> str | None:
    """The execution key stored with the cached run of `nb`'s code cells, or None (no such run)."""
    try:
        record = cache.match_cache_notebook(nb)
    except KeyError:
        return None
    return (record.data or {}).get(KEY_FIELD)


def _store(cache, path: Path, nb, key: str, seconds: float) -> None:
    from jupyter_cache.base import CacheBundleIn

    for cell in nb.cells:  # nbclient's timestamps would enter the cells' hash: MyST-NB looks up the unexecuted one
        cell.metadata.pop("execution", None)
    cache.cache_notebook_bundle(CacheBundleIn(nb, str(path), data={"execution_seconds": seconds, KEY_FIELD: key}),
                                check_validity=False, overwrite=True)


def _code_chapters() -> list[str]:
    out = []
    for stem in book_chapters():
        nb = read_as_mystnb(chapter_path(stem))
        if any(c.cell_type == "code" for c in nb.cells):
            out.append(stem)
    return out


def plan(profile: str, cache_dir: str | os.PathLike | None = None,
         chapters: list[str] | None = None) -> list[dict[str, Any]]:
    """Every code chapter of the book (or of `chapters`) with its key and whether its cached run is current."""
    from jupyter_cache import get_cache


    cache = get_cache(str(cache_dir or default_cache_dir(profile)))
    out = []
    for stem in chapters or _code_chapters():
        nb = read_as_mystnb(chapter_path(stem))
        key = execution_key(stem, profile, nb)
        out.append({"chapter": stem, "key": key["key"], "parts": key,
                    "current": cached_key(cache, nb) == key["key"]})
    return out


# ------------------------------------------------------------------------------------------------ executing
def with_readers(stale: set[str], chapters: set[str]) -> set[str]:
    """`stale` plus the chapters of `chapters` that read what a stale one records (`READS`; the report chapter
    reads every record): what a chapter reads from another is new when that one runs again."""
    out = set(stale)
    changed = True
    while changed:
        changed = False
        for stem, deps in READS.items():
            if stem in chapters and stem not in out and out & set(deps):
                out.add(stem)
                changed = True
    if out and LAST in chapters:
        out.add(LAST)
    return out


def _order(stems: list[str], expected: dict[str, float]) -> list[str]:
    """A chapter that takes several slots (`SLOTS`) first, then the longest (`expected` seconds; unknown counts as
    long), the report chapter last. Nothing runs beside a chapter that takes every slot, so it costs the same wall
    time whenever it runs; run first, it does not wait for both slots to drain, and its readers (`READS`) then run
    beside the other chapters instead of alone at the end. (The claims run's times, the fallback of `expected`,
    are often of cached runs: chapter 11 would otherwise look short and start last.)"""
    return sorted(stems, key=lambda s: (s == LAST, -SLOTS.get(s, 1), -expected.get(s, 600.0)))


def _expected_seconds(profile: str) -> dict[str, float]:
    """Each chapter's last measured wall time in `profile`: ``results/chapter_times.json``, else the claims run's
    provenance (``results/claims/<profile>/provenance.json``) for the chapters the timing script has not seen."""
    out = {}
    prov = results_root() / "claims" / profile / "provenance.json"
    if prov.is_file():
        try:
            chapters = json.loads(prov.read_text()).get("chapters", {})
        except ValueError:  # an unreadable record only costs the order
            chapters = {}
        out.update({s: float(e["wall_s"]) for s, e in chapters.items() if isinstance(e.get("wall_s"), (int, float))})
    for stem, entries in load_times().get("chapters", {}).items():
        e = entries.get(profile) or {}
        if isinstance(e.get("seconds"), (int, float)):
            out[stem] = float(e["seconds"])
    return out


def _run_one(stem: str, profile: str, env: dict[str, str], timeout: int) -> dict[str, Any]:
    """Worker: execute one chapter (as MyST-NB reads it) in a fresh kernel; the executed notebook as JSON."""
    import nbformat


    nb = read_as_mystnb(chapter_path(stem))
    t0 = time.perf_counter()
    try:
        res = execute_chapter(stem, profile, notebook=nb, timeout=timeout, env=env)
    except Exception as e:  # noqa: BLE001 - reported by the parent, the other chapters go on
        lines = [ln for ln in str(e).strip().splitlines() if ln.strip()]
        return {"chapter": stem, "seconds": time.perf_counter() - t0,
                "error": f"{type(e).__name__}: {lines[-1][:300] if lines else ''}"}
    return {"chapter": stem, "seconds": res["seconds"], "notebook": nbformat.writes(res["notebook"])}


def execute_book(profile: str, jobs: int = 2, cache_dir: str | os.PathLike | None = None,
                 chapters: list[str] | None = None, timeout: int = 3600, force: bool = False,
                 log: Callable[[str], None] = print) -> dict[str, Any]:
    """Execute every chapter whose cached run is not current, `jobs` at a time, into the execution cache.

    Returns ``{"chapters": {stem: {"seconds", "cached", "error"?}}, "wall_s", "ok", "cache"}``; a failing chapter
    is reported and left out of the cache (its page then fails the build), the others still run.
    """
    import nbformat
    from jupyter_cache import get_cache

    if profile not in PROFILES:
        raise UserError("unknown profile", "--profile", profile, "one of " + ", ".join(PROFILES))
    check_int("--jobs", jobs, 1, 64)
    check_int("--timeout", timeout, 1, 24 * 3600)
    every = _code_chapters()
    if chapters:
        unknown = [c for c in chapters if c not in every]
        if unknown:
            raise UserError("not a chapter of the book that runs code", "--chapters", " ".join(unknown),
                            f"stems of the {len(every)} chapters of _toc.yml with code ({every[0]} ... {every[-1]})")
    cache_dir = check_output_path("--cache", cache_dir or default_cache_dir(profile), directory=True)
    cache_dir.parent.mkdir(parents=True, exist_ok=True)
    cache = get_cache(str(cache_dir))
    t_start = time.perf_counter()
    rows = plan(profile, cache_dir, chapters or every)
    out: dict[str, Any] = {"profile": profile, "cache": str(cache_dir), "ok": True,
                           "chapters": {r["chapter"]: {"cached": r["current"] and not force} for r in rows}}
    keys = {r["chapter"]: r["key"] for r in rows}
    stale = with_readers({r["chapter"] for r in rows if force or not r["current"]}, set(keys))
    expected = _expected_seconds(profile)
    todo = _order(sorted(stale), expected)
    log(f"{len(rows) - len(todo)} of {len(rows)} chapters current in {cache_dir}; executing {len(todo)}"
        + (f", {jobs} at a time" if len(todo) > 1 and jobs > 1 else ""))
    env = {"BKEDIFF_PROGRESS": os.environ.get("BKEDIFF_PROGRESS", "0"),
           "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
    if jobs > 1:  # chapters side by side: one thread each (torch reads OMP_NUM_THREADS)
        env["OMP_NUM_THREADS"] = os.environ.get("OMP_NUM_THREADS", "1")
    pending, running, done = list(todo), {}, set(every) - set(todo)

    cores_tmp = tempfile.TemporaryDirectory(prefix="bkediff_cores_")  # removed when the pool block ends
    cores_dir = Path(cores_tmp.name)

    def slots(stem: str) -> int:
        """The slots a running chapter holds: `SLOTS`' number until the chapter says it uses fewer cores
        (`experiments.chapter.cores_in_use` writes its file)."""
        n = min(SLOTS.get(stem, 1), jobs)
        if n > 1:
            try:
                n = min(n, max(1, int((cores_dir / f"{stem}.cores").read_text())))
            except (OSError, ValueError):  # not written (yet): the chapter keeps its slots
                pass
        return n

    def ready(stem: str) -> bool:
        deps = set(every) - {LAST} if stem == LAST else set(READS.get(stem, ()))
        return not (deps & (set(todo) - done))

    with ProcessPoolExecutor(max_workers=max(1, min(jobs, len(todo) or 1))) as pool, cores_tmp:
        while pending or running:
            while (nxt := next((s for s in pending if ready(s)), None)) and \
                    (not running or sum(map(slots, running.values())) + slots(nxt) <= jobs):
                pending.remove(nxt)
                if nxt == LAST:  # its key covers the records the chapters just wrote
                    keys[nxt] = execution_key(nxt, profile)["key"]
                log(f"  {nxt} ..." + (f" (last measured: {expected[nxt]:.0f} s)" if nxt in expected else ""))
                chapter_env = {**env, CORES_ENV: str(cores_dir / f"{nxt}.cores"),
                               LOG_ENV: str(cores_dir / f"{nxt}.claims")}  # the claim ids it records
                running[pool.submit(_run_one, nxt, profile, chapter_env, timeout)] = nxt
            # a chapter holding several slots may give some back before it ends: look again every second
            poll = 1.0 if any(SLOTS.get(s, 1) > 1 for s in running.values()) else None
            finished, _ = wait(running, timeout=poll, return_when=FIRST_COMPLETED)
            for fut in finished:
                stem = running.pop(fut)
                res = fut.result()
                done.add(stem)
                entry = out["chapters"][stem]
                entry["seconds"] = round(res["seconds"], 1)
                log_file = cores_dir / f"{stem}.claims"
                entry["claims"] = sorted(set(log_file.read_text().split())) if log_file.exists() else []
                entry["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
                if "error" in res:
                    entry["error"] = res["error"]
                    out["ok"] = False
                    log(f"  {stem}: FAILED after {res['seconds']:.0f} s: {res['error']}")
                    continue
                _store(cache, chapter_path(stem), nbformat.reads(res["notebook"], as_version=4), keys[stem],
                       res["seconds"])
                log(f"  {stem}: {res['seconds']:.0f} s")
    out["wall_s"] = round(time.perf_counter() - t_start, 1)
    if profile in recording_profiles() and todo:  # this run wrote results/claims/<profile>/: say which run it was

        ran = {s: e for s, e in out["chapters"].items() if not e.get("cached")}
        write_run_provenance(profile, {s: e for s, e in ran.items() if e.get("claims") or "error" in e},
                             f"make book (python -m bkediff_minimal execute --profile {profile} --jobs {jobs})",
                             out["wall_s"], jobs, ok=out["ok"])
    return out


def times_table(result: dict[str, Any]) -> str:
    """The per-chapter times of an `execute_book` result, as plain text."""
    lines = [f"{'chapter':<26} {'seconds':>8}"]
    for stem, e in result["chapters"].items():
        lines.append(f"{stem:<26} {'cached' if e.get('cached') else e.get('seconds', '-'):>8}"
                     + ("  FAILED" if "error" in e else ""))
    lines.append(f"{'wall':<26} {result['wall_s']:>8}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ command
def _args(p) -> None:
    p.add_argument("--profile", default=os.environ.get("BKEDIFF_PROFILE") or "book",
                   help="profile to execute the chapters in (default: BKEDIFF_PROFILE, else book)")
    p.add_argument("--jobs", type=int, default=2, help="chapters at a time (default 2: the two cores)")
    p.add_argument("--chapters", nargs="+", help="only these chapters (stems); default every chapter with code")
    p.add_argument("--cache", help="execution cache folder (default _build/.jupyter_cache/<profile>)")
    p.add_argument("--force", action="store_true", help="execute even the chapters whose cached run is current")
    p.add_argument("--timeout", type=int, default=3600, help="seconds per cell (default 3600)")
    p.add_argument("--times", help="write the per-chapter times to this JSON file")


def _run(args) -> int:
    if args.times:  # refused before hours of execution, not after
        check_output_path("--times", args.times)
    res = execute_book(args.profile, jobs=args.jobs, cache_dir=args.cache, chapters=args.chapters,
                       timeout=args.timeout, force=args.force)
    print(times_table(res))
    if args.times:
        Path(args.times).parent.mkdir(parents=True, exist_ok=True)
        Path(args.times).write_text(json.dumps(res, indent=1) + "\n")
    if not res["ok"]:  # each failure was named above with its cell's error; the others are cached
        failed = [s for s, e in res["chapters"].items() if "error" in e]
        print(f"error: {len(failed)} chapter(s) failed: {', '.join(failed)}", file=sys.stderr, flush=True)
        return 1
    return 0
