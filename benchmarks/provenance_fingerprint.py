"""Cost of the code fingerprints behind every cached and recorded result, this tree against an earlier commit.

    python benchmarks/provenance_fingerprint.py [--before 323d506] [--calls 10]

A chapter fingerprints the same import closures many times (each `experiments.cached` call, each recorded study's
standing, each claim record). Each tree runs, in a fresh process, ``--calls`` fingerprints of the closure of
`pusht.study_report` and `pusht.error_analysis` (what chapter 13 reads; 59 modules) and prints the first call's
time, the median of the others, and the hashes, which must not depend on the call.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from earlier_commit import ROOT, checkout, run_json  # noqa: E402

ROOTS = ["bkediff_minimal.pusht.study_report", "bkediff_minimal.pusht.error_analysis"]

CALLS = r"""
import json, statistics, sys, time
from bkediff_minimal.experiments.provenance import current_tree
roots, n = sys.argv[1].split(","), int(sys.argv[2])
walls, hashes = [], set()
for _ in range(n):
    t0 = time.perf_counter()
    fp = current_tree().fingerprint(roots)
    walls.append(time.perf_counter() - t0)
    hashes.add(fp["hash"])
print(json.dumps({"first_s": walls[0], "later_s": statistics.median(walls[1:]), "hashes": sorted(hashes),
                  "modules": len(fp["modules"])}))
"""


def run(tree: Path, calls: int) -> dict:
    return run_json(tree, CALLS, ",".join(ROOTS), calls)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", default="323d506", help="the commit to compare with (default 323d506, before the "
                                                       "per-file cache of parsed sources)")
    p.add_argument("--calls", type=int, default=10)
    a = p.parse_args(argv)
    if not 2 <= a.calls <= 1000:
        p.error(f"--calls must lie in [2, 1000], got {a.calls}")
    with checkout(a.before) as wt:
        before = run(wt, a.calls)
    this = run(ROOT, a.calls)
    print(f"{a.calls} fingerprints of the closure of {', '.join(ROOTS)} ({this['modules']} modules), one process each")
    print(f"{'tree':<20} {'first call s':>13} {'later calls s (median)':>23}  hashes")
    for label, r in ((f"before ({a.before})", before), ("this tree", this)):
        print(f"{label:<20} {r['first_s']:13.3f} {r['later_s']:23.4f}  {r['hashes']}")
    print(f"later calls: {before['later_s'] / this['later_s']:.0f}x faster; one hash per tree: "
          f"{len(before['hashes']) == 1 and len(this['hashes']) == 1}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
