"""Measure how long each chapter takes as a notebook and record it for the chapters' first cells.

    .venv/bin/python benchmarks/chapter_times.py --profile ci                 # every chapter of _toc.yml
    .venv/bin/python benchmarks/chapter_times.py --profile book 02_mercer_spectra 20_conwip_line
    .venv/bin/python benchmarks/chapter_times.py --profile ci --no-record     # print only

Each chapter runs the way JupyterLab runs it (`bkediff_minimal.experiments.chapter.execute_chapter`: jupytext
reads the MyST file, a fresh python3 kernel executes every cell in the chapter's folder) in a new, empty artifact
cache of its own, so its time includes everything it computes, also what an earlier chapter would have cached.
Then it runs again in a fresh kernel on the cache the first run left: the time of picking a chapter up again
after a kernel restart. Both wall times go to ``results/chapter_times.json`` with the kernel's CPU time, the date,
commit, machine and load average (on a shared machine the wall time grows with the load; the CPU time much less).
A chapter whose cell fails is reported and not recorded; any other error stops the script.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from nbclient.exceptions import CellExecutionError

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bkediff_minimal.experiments.chapter import (  # noqa: E402
    code_chapters,
    execute_chapter,
    format_duration,
    git_state,
    record_time,
    times_path,
    times_table,
)
from bkediff_minimal.experiments.config import PROFILES  # noqa: E402
from bkediff_minimal.experiments.machine import machine_description  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("chapters", nargs="*", help="chapter stems (default: every chapter of _toc.yml that runs code)")
    ap.add_argument("--profile", required=True, choices=PROFILES)
    ap.add_argument("--no-rerun", action="store_true", help="skip the second run from the cache")
    ap.add_argument("--no-record", action="store_true", help="print the times, write nothing")
    ap.add_argument("--timeout", type=int, default=3600, help="seconds per cell")
    args = ap.parse_args(argv)

    chapters = args.chapters or code_chapters()
    env = {"BKEDIFF_PROGRESS": "0", "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
    failed = []
    for ch in chapters:
        with tempfile.TemporaryDirectory(prefix=f"bkediff_times_{ch}_") as cache:
            load0 = os.getloadavg()
            started = time.strftime("%Y-%m-%dT%H:%M:%S")
            try:
                first = execute_chapter(ch, args.profile, artifacts=cache, timeout=args.timeout, env=env)
                again = None if args.no_rerun else execute_chapter(ch, args.profile, artifacts=cache,
                                                                    timeout=args.timeout, env=env)
            except CellExecutionError as err:  # a failing cell: say which chapter, go on with the others
                print(f"{ch:26s} FAILED in profile {args.profile}: {str(err)[-600:]}")
                failed.append(ch)
                continue
        rnd = lambda x: None if x is None else round(x, 1)  # noqa: E731
        entry = {
            "seconds": rnd(first["seconds"]),
            "cached_seconds": None if again is None else rnd(again["seconds"]),
            "cpu_seconds": rnd(first["cpu_seconds"]),
            "cached_cpu_seconds": None if again is None else rnd(again["cpu_seconds"]),
            "date": started,
            **git_state(),
            "machine": machine_description(),
            "load_average_before": [round(x, 2) for x in load0],
            "load_average_after": [round(x, 2) for x in os.getloadavg()],
        }
        cached_text = "" if again is None else f", again from its cache {format_duration(again['seconds'])}"
        print(f"{ch:26s} {args.profile:5s} {format_duration(first['seconds'])}{cached_text}", flush=True)
        if not args.no_record:
            record_time(ch, args.profile, entry)
    if not args.no_record:
        print("recorded in", times_path())
        print(times_table())
    if failed:
        print("failed:", " ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
