"""`make book` of this checkout against an earlier commit's, in one run: a rebuild, or a build from nothing.

    python benchmarks/book_build_bench.py --before acdde99 [--artifacts _artifacts]   # rebuild, nothing changed
    python benchmarks/book_build_bench.py --before acdde99 --from-nothing             # empty caches (~1 hour)

Each build runs in a ``git worktree`` of its commit (the checkout is left alone), with the interpreter running
this script (its ``jupyter-book`` next to it), ``BKEDIFF_PROGRESS=0``, one OpenBLAS thread and
``BKEDIFF_RECORD_CLAIMS=book``, as the Makefile sets them:

* **before**: ``jupyter-book build . --all`` as the earlier commit's ``make book`` ran it (``execute_notebooks:
  force``: Jupyter Book executes every chapter, one after the other);
* **now**: ``make book``'s two steps, ``python -m bkediff_minimal execute --jobs 2`` (two chapters at a time into
  the execution cache) and ``jupyter-book build`` from that cache.

Rebuild (default): both read the same warm artifact cache (`--artifacts`; fill it first with ``make book``); *now*
runs once untimed to fill its execution cache, then timed: the rebuild a reader does after pulling a change to the
prose, or after nothing at all. ``--from-nothing``: each build gets its own empty artifact cache and ``_build``, so
both compute everything; *before* first, then *now*. Prints both wall times and their ratio; with
``--from-nothing`` also the per-chapter times of *now*.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _worktree(commit: str, where: Path) -> Path:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), commit], check=True,
                   capture_output=True)
    return where


def _timed(cmds: list[list[str]], cwd: Path, env: dict) -> float:
    t0 = time.perf_counter()
    for c in cmds:
        out = subprocess.run(c, cwd=cwd, env=env, capture_output=True, text=True)
        if out.returncode != 0:
            sys.exit(f"error: {' '.join(c[:3])} ... failed in {cwd} (exit {out.returncode}):\n{out.stderr[-3000:]}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", required=True, help="the earlier commit (its make book ran jupyter-book --all)")
    p.add_argument("--profile", default="book", choices=("ci", "book"))
    p.add_argument("--from-nothing", action="store_true", help="empty artifact caches for both builds")
    p.add_argument("--artifacts", default=str(ROOT / "_artifacts"), help="rebuild: the warm artifact cache both read")
    a = p.parse_args(argv)
    if not a.from_nothing and not Path(a.artifacts).is_dir():
        sys.exit(f"error: no artifact cache (--artifacts = {a.artifacts!r}; expected a folder: run make book first)")
    env = dict(os.environ, BKEDIFF_PROFILE=a.profile, BKEDIFF_PROGRESS="0", OPENBLAS_NUM_THREADS="1",
               BKEDIFF_RECORD_CLAIMS="book", PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    jb = [str(BIN / "jupyter-book"), "build", ".", "--all"]
    with tempfile.TemporaryDirectory(prefix="bench_book_") as tmp:
        before, now = Path(tmp) / "before", Path(tmp) / "now"
        art = {w: (Path(tmp) / f"artifacts_{w.name}" if a.from_nothing else Path(a.artifacts).resolve())
               for w in (before, now)}
        try:
            _worktree(a.before, before)
            _worktree("HEAD", now)
            # the installed package is this checkout's: each build imports its own tree (PYTHONPATH comes first)
            t_before = _timed([jb], before, dict(env, PYTHONPATH=str(before), BKEDIFF_ARTIFACTS=str(art[before])))
            steps = [[sys.executable, "-m", "bkediff_minimal", "execute", "--profile", a.profile, "--jobs", "2",
                      "--times", str(now / "_build" / "execution_times.json")], jb]
            env_now = dict(env, PYTHONPATH=str(now), BKEDIFF_ARTIFACTS=str(art[now]),
                           BKEDIFF_BOOK_CACHE=str(now / "_build" / ".jupyter_cache" / a.profile))
            t_fill = None if a.from_nothing else _timed(steps, now, env_now)
            t_now = _timed(steps, now, env_now)
            times = json.loads((now / "_build" / "execution_times.json").read_text())
        finally:
            for w in (before, now):
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(w)],
                               capture_output=True)
    what = "from nothing (empty artifact caches)" if a.from_nothing else f"rebuild, warm artifact cache {a.artifacts}"
    print(f"make book, profile {a.profile}, {what}")
    print(f"before ({a.before}: jupyter-book build --all, chapters one after the other): {t_before:7.1f} s")
    print(f"now    (execute --jobs 2, then build from the execution cache):       {t_now:7.1f} s"
          + ("" if t_fill is None else f"   (first fill of the execution cache: {t_fill:.1f} s)"))
    print(f"speed-up: {t_before / t_now:.2f}x")
    if a.from_nothing:
        print(f"now, per chapter (s, book order; execute wall {times['wall_s']} s):")
        for stem, e in times["chapters"].items():
            print(f"  {stem:<26} {e.get('seconds', 'cached')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
