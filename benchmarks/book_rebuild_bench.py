"""A rebuild of the book with nothing changed: this checkout against an earlier commit, in one run.

    python benchmarks/book_rebuild_bench.py --before acdde99 [--profile book] [--artifacts _artifacts]

Both builds read the same warm artifact cache (`--artifacts`, default this checkout's ``_artifacts/``; fill it
first with ``make book``), each in a ``git worktree`` of its commit so that the checkout is left alone:

* **before**: ``jupyter-book build . --all`` as the earlier commit's ``make book`` ran it (``execute_notebooks:
  force``: every chapter executes again, its results coming from the artifact cache);
* **now**: ``make book``'s two steps (``python -m bkediff_minimal execute`` then ``jupyter-book build`` from the
  execution cache), run once untimed to fill the execution cache and then timed: the rebuild a reader does after
  pulling a change to the prose, or after nothing at all.

Prints both wall times and their ratio. Both run with the interpreter running this script (its ``jupyter-book``
next to it), ``BKEDIFF_PROGRESS=0`` and one OpenBLAS thread, as the Makefile sets them.
"""
from __future__ import annotations

import argparse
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
    p.add_argument("--artifacts", default=str(ROOT / "_artifacts"), help="the warm artifact cache both read")
    a = p.parse_args(argv)
    if not Path(a.artifacts).is_dir():
        sys.exit(f"error: no artifact cache (--artifacts = {a.artifacts!r}; expected a folder: run make book first)")
    env = dict(os.environ, BKEDIFF_ARTIFACTS=str(Path(a.artifacts).resolve()), BKEDIFF_PROFILE=a.profile,
               BKEDIFF_PROGRESS="0", OPENBLAS_NUM_THREADS="1", BKEDIFF_RECORD_CLAIMS="book",
               PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    with tempfile.TemporaryDirectory(prefix="bench_rebuild_") as tmp:
        before, now = Path(tmp) / "before", Path(tmp) / "now"
        try:
            _worktree(a.before, before)
            _worktree("HEAD", now)
            # the installed package is this checkout's; each build must import its own tree
            t_before = _timed([[str(BIN / "jupyter-book"), "build", ".", "--all"]], before,
                              dict(env, PYTHONPATH=str(before)))
            steps = [[sys.executable, "-m", "bkediff_minimal", "execute", "--profile", a.profile, "--jobs", "2"],
                     [str(BIN / "jupyter-book"), "build", ".", "--all"]]
            env_now = dict(env, PYTHONPATH=str(now), BKEDIFF_BOOK_CACHE=str(now / "_build" / ".jupyter_cache" /
                                                                             a.profile))
            t_fill = _timed(steps, now, env_now)
            t_now = _timed(steps, now, env_now)
        finally:
            for w in (before, now):
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(w)],
                               capture_output=True)
    print(f"book rebuild with nothing changed, profile {a.profile}, warm artifact cache {a.artifacts}")
    print(f"before ({a.before}: jupyter-book build --all, every chapter executes): {t_before:7.1f} s")
    print(f"now    (execute + build from the execution cache):          {t_now:7.1f} s"
          f"   (first fill of the execution cache: {t_fill:.1f} s)")
    print(f"speed-up: {t_before / t_now:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
