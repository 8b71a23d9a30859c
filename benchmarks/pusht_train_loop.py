"""PushT training loop throughput, this tree against an earlier commit, in one run, and the same weights from both.

    python benchmarks/pusht_train_loop.py [--before e801f25] [--steps 400] [--size book] [--repeats 3]

Each run trains the white-MSE arm of the ``--size`` recipe (`PolicyTrainConfig.for_profile`; ``book``: the
0.27M-parameter net at batch 128, the book's live run) for ``--steps`` steps with `pusht.train.train_policy`, the
real loop (batches, AdamW, EMA, validation at the epoch ends), in a fresh process on one torch thread, alternately
at ``--before`` (checked out beside this tree) and here. Prints each tree's median samples per second, the ratio,
and a hash of each run's EMA weights: a change that only makes the loop faster leaves them equal.

Timings depend on what else runs on the machine; the two trees run alternately so that both see the same load.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from earlier_commit import ROOT, checkout, run_json  # noqa: E402

TRAIN = r"""
import hashlib, json, sys, tempfile, time, torch
torch.set_num_threads(1)
from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy
cfg = PolicyTrainConfig.for_profile(sys.argv[1], arm="white-mse", steps=int(sys.argv[2]))
with tempfile.TemporaryDirectory() as wd:
    t0 = time.perf_counter()
    r = train_policy(cfg, wd, show_progress=False)
    wall = time.perf_counter() - t0
h = hashlib.sha256()
for k, v in sorted(r.policy.model.state_dict().items()):
    h.update(k.encode() + v.detach().contiguous().numpy().tobytes())
print(json.dumps({"wall_s": wall, "samples_per_s": cfg.steps * cfg.batch_size / wall, "weights": h.hexdigest()[:16]}))
"""


def run(tree: Path, size: str, steps: int) -> dict:
    return run_json(tree, TRAIN, size, steps)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", default="e801f25", help="the commit to compare with (default e801f25, before the "
                                                       "multi-tensor AdamW and EMA)")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--size", default="book", help="the recipe's profile: ci, book or full (default book)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    if not 20 <= a.steps <= 100_000:
        p.error(f"--steps must lie in [20, 100000], got {a.steps}")
    if not 1 <= a.repeats <= 20:
        p.error(f"--repeats must lie in [1, 20], got {a.repeats}")
    if a.size not in ("ci", "book", "full"):
        p.error(f"--size must be one of ci, book, full, got {a.size!r}")
    res: dict[str, list[dict]] = {"before": [], "this": []}
    with checkout(a.before) as wt:
        for _ in range(a.repeats):
            res["before"].append(run(wt, a.size, a.steps))
            res["this"].append(run(ROOT, a.size, a.steps))
    med = {k: statistics.median(x["samples_per_s"] for x in v) for k, v in res.items()}
    print(f"white-MSE, {a.size} recipe, {a.steps} steps, one torch thread, load average {os.getloadavg()[0]:.2f}")
    print(f"{'tree':<22} {'samples/s (median)':>19} {'runs':>28}  EMA weights")
    for k, label in (("before", f"before ({a.before})"), ("this", "this tree")):
        runs = ", ".join(f"{x['samples_per_s']:.0f}" for x in res[k])
        print(f"{label:<22} {med[k]:19.0f} {runs:>28}  {sorted({x['weights'] for x in res[k]})}")
    same = {x["weights"] for x in res["before"]} == {x["weights"] for x in res["this"]}
    print(f"this / before: {med['this'] / med['before']:.3f}x; the same EMA weights: {same}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
