"""How long the command line takes to answer before any work: ``--help`` of the whole CLI and of two commands, and a
refusal of a bad value, here and at an earlier commit, in one run.

    python benchmarks/cli_startup.py [--before 7c19661] [--repeats 7]

Since the commands are declared in `cli.COMMANDS` and only the command asked for imports its module, a command that
needs no torch (``report``, ``pusht-dataset``, a refusal of ``pusht-study``'s options) no longer imports every
command's module first. Each command runs in a fresh interpreter, alternately in both trees, ``--repeats`` times;
prints the median wall seconds per command in each tree and the ratio before / now.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from earlier_commit import ROOT, checkout  # noqa: E402

COMMANDS = (["--help"], ["report", "--help"], ["pusht-dataset", "--help"], ["pusht-train", "--help"],
            ["report", "--profile", "bogus"])


def _wall(tree: Path, argv: list[str]) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree), BKEDIFF_PROGRESS="0", OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "bkediff_minimal", *argv], env=env, cwd=tree, capture_output=True)
    return time.perf_counter() - t0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", default="7c19661", help="the commit to compare with (default 7c19661)")
    p.add_argument("--repeats", type=int, default=7, help="runs per command and tree (default 7)")
    a = p.parse_args()
    if not 1 <= a.repeats <= 100:
        print(f"error: invalid value (--repeats = {a.repeats}; expected an integer in [1, 100])", file=sys.stderr)
        return 2
    with checkout(a.before) as before:
        for argv in COMMANDS:
            runs = {"before": [], "now": []}
            _wall(before, argv), _wall(ROOT, argv)  # warm the file cache of both trees
            for _ in range(a.repeats):
                runs["before"].append(_wall(before, argv))
                runs["now"].append(_wall(ROOT, argv))
            b, n = statistics.median(runs["before"]), statistics.median(runs["now"])
            print(f"{' '.join(argv):28s} before {b:6.2f} s   now {n:6.2f} s   before / now {b / n:5.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
