"""What the before-and-after benchmarks share: an earlier commit checked out beside this tree, and code run in it.

`checkout(commit)` yields a ``git worktree`` of `commit` in a temporary folder (the checkout itself is left alone)
and removes it afterwards; `run_json(tree, code, *args)` runs `code` in a fresh interpreter with `tree` first on
the import path and returns the JSON object its last line prints. A benchmark times the same code in both trees, in
one invocation, so that both see the same machine and load.
"""
from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Iterator

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def checkout(commit: str) -> Iterator[Path]:
    """A worktree of `commit` for the duration of the block; one line and exit status 2 if it is not a commit."""
    with tempfile.TemporaryDirectory(prefix="bench_before_") as tmp:
        wt = Path(tmp) / "before"
        r = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), commit],
                           capture_output=True, text=True)
        if r.returncode:
            print(f"error: --before {commit!r} is not a commit of this repository", file=sys.stderr)
            raise SystemExit(2)
        try:
            yield wt
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)


def run_json(tree: Path, code: str, *args, env: dict | None = None) -> dict:
    """`code` run as ``python -c`` in `tree` (on the import path, as the working directory) with `args`; the JSON
    object of its last printed line. One torch/OpenMP thread and no progress bars unless `env` says otherwise."""
    full = dict(os.environ, PYTHONPATH=str(tree), BKEDIFF_PROGRESS="0", OMP_NUM_THREADS="1", **(env or {}))
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], env=full, capture_output=True, text=True,
                         cwd=tree)
    if out.returncode:
        raise SystemExit(f"the benchmark's code failed in {tree}:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])
