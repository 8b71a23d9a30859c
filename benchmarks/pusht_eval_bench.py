"""Episodes per second of the PushT evaluator: this checkout against an earlier commit, in one run.

    python benchmarks/pusht_eval_bench.py --before 5587fcd [--episodes 50] [--workers 2]

Both evaluate the shipped white-MSE policy (DDIM-10, eta 1, the study's headline sampler) on the same seeds, each in
a fresh process with one torch thread per worker: the earlier commit (checked out with ``git worktree`` into a
temporary folder) one episode at a time per worker, as it could; this checkout one episode at a time and in
lockstep batches. Prints seconds, episodes per second, the ratios and the scores (the batched scores agree with the
one-by-one ones up to floating-point rounding of the batched network).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from earlier_commit import ROOT, checkout, run_json  # noqa: E402

WEIGHTS = ROOT / "results" / "pusht" / "weights" / "white-mse.pt"

RUN = r"""
import json, sys, time, torch
torch.set_num_threads(1)
from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
from bkediff_minimal.pusht.policy import policy_factory
weights, n, workers, batch = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
kw = dict(n_episodes=n, max_steps=300, n_workers=workers)
if batch > 1:
    kw["batch_size"] = batch
t0 = time.perf_counter()
r = evaluate(policy_factory(weights, "ddim", 10, 1.0), PushTEvalConfig(**kw), desc="bench")
print(json.dumps({"wall_s": time.perf_counter() - t0, "score": r["mean_score"]}))
"""


def run(tree: Path, n: int, workers: int, batch: int) -> dict:
    return run_json(tree, RUN, WEIGHTS, n, workers, batch)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", required=True, help="the earlier commit to compare against")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    with checkout(a.before) as wt:
        rows = {"before (one by one)": run(wt, a.episodes, a.workers, 1),
                "now (one by one)": run(ROOT, a.episodes, a.workers, 1),
                "now (lockstep batches)": run(ROOT, a.episodes, a.workers, -(-a.episodes // a.workers))}
    base = rows["before (one by one)"]["wall_s"]
    print(f"{a.episodes} episodes x 300 steps, DDIM-10 eta 1, {a.workers} workers, 1 torch thread each")
    print(f"{'evaluator':<24} {'s':>7} {'episodes/s':>11} {'speed-up':>9} {'score':>7}")
    for k, r in rows.items():
        print(f"{k:<24} {r['wall_s']:7.1f} {a.episodes / r['wall_s']:11.2f} {base / r['wall_s']:8.1f}x "
              f"{r['score']:7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
