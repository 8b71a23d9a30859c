"""The frozen inference copy of the policy network (`nets.frozen`): per call, and per lockstep evaluation, in one run.

    python benchmarks/pusht_frozen_inference.py [--before 45d9024] [--episodes 25] [--repeats 3]

1. One process, one torch thread: the shipped white-MSE policy's network (1.0M parameters) called at batch 25
   (one worker's share of a 50-episode lockstep evaluation) eagerly and through `FrozenInference`, alternately,
   200 calls each, ``--repeats`` times; prints the median milliseconds per call and checks that the outputs are
   the same bits.
2. One worker's lockstep share (``--episodes`` episodes of DDIM-10, eta 1, in one batch) at ``--before`` (the
   commit before the frozen copy, checked out beside this tree) and here, each in a fresh process after a
   two-episode warm-up, alternately ``--repeats`` times; prints the median seconds, the ratio, the time to load
   the policy (and here, to trace it) and the score, which must agree.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from earlier_commit import ROOT, checkout, run_json  # noqa: E402

WEIGHTS = ROOT / "results" / "pusht" / "weights" / "white-mse.pt"

CALLS = r"""
import json, sys, time, torch
torch.set_num_threads(1)
from bkediff_minimal.nets import FrozenInference
from bkediff_minimal.pusht.policy import DiffusionPolicy
net = DiffusionPolicy.load(sys.argv[1]).model.eval()
g = torch.Generator().manual_seed(0)
x, t = torch.randn(25, 16, 2, generator=g), torch.randint(0, 100, (25,), generator=g)
c = torch.randn(25, 10, generator=g)
frozen = FrozenInference(net)
def per_call(f, n=200):
    for _ in range(10):
        f(x, t, c)
    t0 = time.perf_counter()
    for _ in range(n):
        f(x, t, c)
    return (time.perf_counter() - t0) / n * 1e3
with torch.no_grad():
    same = bool(torch.equal(frozen(x, t, c), net(x, t, c)))
    rows = [(per_call(net), per_call(frozen)) for _ in range(int(sys.argv[2]))]
print(json.dumps({"eager_ms": [r[0] for r in rows], "frozen_ms": [r[1] for r in rows], "same_bits": same}))
"""

SHARE = r"""
import json, sys, time, torch
torch.set_num_threads(1)
from bkediff_minimal.pusht.evaluate import run_episodes
from bkediff_minimal.pusht.policy import policy_factory
t0 = time.perf_counter()
policy = policy_factory(sys.argv[1], "ddim", 10, 1.0)()
seeds = [100000 + i for i in range(int(sys.argv[2]))]
run_episodes(policy, seeds[:2], max_steps=16)  # warm-up (and, here, the trace)
t1 = time.perf_counter()
res = run_episodes(policy, seeds)
t2 = time.perf_counter()
print(json.dumps({"load_s": t1 - t0, "wall_s": t2 - t1, "score": sum(r["max_reward"] for r in res) / len(res)}))
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", default="45d9024", help="the commit before the frozen copy (default 45d9024)")
    p.add_argument("--episodes", type=int, default=25)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    if not 1 <= a.repeats <= 20:
        p.error(f"--repeats must lie in [1, 20], got {a.repeats}")
    if not 2 <= a.episodes <= 1000:
        p.error(f"--episodes must lie in [2, 1000], got {a.episodes}")
    calls = run_json(ROOT, CALLS, WEIGHTS, a.repeats)
    e, f = statistics.median(calls["eager_ms"]), statistics.median(calls["frozen_ms"])
    print(f"network call at batch 25, one thread: eager {e:.2f} ms, frozen {f:.2f} ms ({e / f:.2f}x); "
          f"the same bits: {calls['same_bits']}")
    runs = {"before": [], "now": []}
    with checkout(a.before) as wt:
        for _ in range(a.repeats):
            runs["before"].append(run_json(wt, SHARE, WEIGHTS, a.episodes))
            runs["now"].append(run_json(ROOT, SHARE, WEIGHTS, a.episodes))
    med = {k: statistics.median(r["wall_s"] for r in v) for k, v in runs.items()}
    print(f"{a.episodes} episodes in lockstep, DDIM-10 eta 1, one thread (median of {a.repeats}):")
    for k, v in runs.items():
        print(f"  {k:<7} {med[k]:6.2f} s   load{' + trace' if k == 'now' else ''} "
              f"{statistics.median(r['load_s'] for r in v):.2f} s   score {v[0]['score']:.4f}")
    print(f"  before / now: {med['before'] / med['now']:.2f}x; the same scores: "
          f"{len({round(r['score'], 12) for v in runs.values() for r in v}) == 1}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
