"""Wall time of a part of the book, executed from nothing and then from the artifact cache.

    .venv/bin/python benchmarks/book_part_timing.py book/10_pusht_benchmark.md book/11_pusht_training.md \
        book/12_pusht_residual.md [--profile book] [--fresh-artifacts DIR] [--json out.json]

Runs the strict build of the given chapters (`tests/build_chapters.sh`) twice under the profile: the first time with
an empty artifact folder (`--fresh-artifacts`, default a new temporary folder: everything is computed), the second
time with the folder the first run filled (everything cached). Prints both wall times, the machine and its load.
Other work on the machine slows the first run: say what else ran when quoting the numbers.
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


def build(chapters: list[str], profile: str, artifacts: Path) -> tuple[float, int]:
    env = dict(os.environ, BKEDIFF_PROFILE=profile, BKEDIFF_ARTIFACTS=str(artifacts), BKEDIFF_PROGRESS="0",
               OPENBLAS_NUM_THREADS="1")
    t0 = time.perf_counter()
    r = subprocess.run(["bash", str(ROOT / "tests" / "build_chapters.sh"), *chapters], cwd=ROOT, env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode:
        print(r.stdout[-3000:], r.stderr[-3000:], file=sys.stderr)
    return wall, r.returncode


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("chapters", nargs="+")
    p.add_argument("--profile", default="book")
    p.add_argument("--fresh-artifacts", default=None, help="empty folder for the from-nothing run (default: new tmp)")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    art = Path(a.fresh_artifacts) if a.fresh_artifacts else Path(tempfile.mkdtemp(prefix="bkediff_art_"))
    art.mkdir(parents=True, exist_ok=True)
    if any(art.iterdir()):
        raise SystemExit(f"--fresh-artifacts {art} is not empty")
    load0 = os.getloadavg()
    cold, rc1 = build(a.chapters, a.profile, art)
    warm, rc2 = build(a.chapters, a.profile, art)
    res = dict(chapters=a.chapters, profile=a.profile, from_nothing_s=cold, cached_s=warm, ok=not (rc1 or rc2),
               artifacts=str(art), load_before=load0, load_after=os.getloadavg(), cores=os.cpu_count(),
               finished=time.strftime("%Y-%m-%dT%H:%M:%S"))
    print(json.dumps(res, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
