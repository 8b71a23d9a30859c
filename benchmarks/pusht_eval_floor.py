"""Where the time of a batched PushT evaluation goes, and the fastest it could be on this CPU.

    python benchmarks/pusht_eval_floor.py [--before 5587fcd] [--episodes 50] [--workers 2] [--repeats 3]

One worker's share of the episodes (``--episodes / --workers``; the workers run side by side on their own cores, so
a worker's time is the evaluation's wall time) of the shipped white-MSE policy (DDIM-10, eta 1) is run in lockstep
in a fresh process with one torch thread, three times:

1. plain, for the wall time (the median of ``--repeats`` runs);
2. under the torch profiler, for the share of the policy's time spent in the convolutions (``aten::*convolution*``
   self time: oneDNN's kernels, the part no Python or framework change can remove at these shapes), the rest of
   the network (GroupNorm, Mish, FiLM, the linear layers, the framework's per-operator cost) and the environment
   (pymunk and the coverage reward);
3. with the environment's ``step`` timed on its own (the rest of that run's time is the policy's).

The *floor* is the time left if everything but the convolutions and the environment cost nothing. The ratio of the
earlier commit's one-by-one wall time (run in the same invocation, as `pusht_eval_bench.py` does) to that floor is
the largest speed-up any change of the evaluator's own code could give, short of fewer FLOPs (a smaller network,
fewer sampler steps) or faster convolution kernels.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from earlier_commit import ROOT, checkout, run_json  # noqa: E402
from pusht_eval_bench import WEIGHTS, run  # noqa: E402  (the earlier commit's one-by-one evaluation)

SHARE = r"""
import json, sys, time, torch
torch.set_num_threads(1)
from torch.profiler import ProfilerActivity, profile
from bkediff_minimal.pusht import env as penv
from bkediff_minimal.pusht.evaluate import run_episodes
from bkediff_minimal.pusht.policy import policy_factory
weights, n = sys.argv[1], int(sys.argv[2])  # argv[3]: repeats of the plain run
seeds = [100000 + i for i in range(n)]
policy = policy_factory(weights, "ddim", 10, 1.0)()
run_episodes(policy, seeds[:2], max_steps=16)  # warm-up: oneDNN primitives, first allocations
walls = []
for _ in range(int(sys.argv[3])):
    t0 = time.perf_counter()
    ref = run_episodes(policy, seeds)
    walls.append(time.perf_counter() - t0)
wall = sorted(walls)[len(walls) // 2]
with profile(activities=[ProfilerActivity.CPU]) as prof:
    run_episodes(policy, seeds)
ev = prof.key_averages()
conv = sum(e.self_cpu_time_total for e in ev if "convolution" in e.key) / 1e6
env_s, step = [0.0], penv.PushTEnv.step
def timed(self, action):
    t = time.perf_counter()
    out = step(self, action)
    env_s[0] += time.perf_counter() - t
    return out
penv.PushTEnv.step = timed
t0 = time.perf_counter()
run_episodes(policy, seeds)
wall_timed = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "conv_s_profiled": conv,
                  "env_s": env_s[0], "wall_timed_s": wall_timed, "steps": int(sum(r["length"] for r in ref)),
                  "score": float(sum(r["max_reward"] for r in ref) / n)}))
"""

def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", default="5587fcd", help="the commit before batched evaluation (default 5587fcd)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3, help="runs of the before and the plain timing (median)")
    a = p.parse_args(argv)
    if not 1 <= a.repeats <= 20:
        p.error(f"--repeats must lie in [1, 20], got {a.repeats}")
    if not 1 <= a.workers <= a.episodes:
        p.error(f"--workers must lie in [1, --episodes={a.episodes}], got {a.workers}")
    share = -(-a.episodes // a.workers)
    with checkout(a.before) as wt:
        runs = [run(wt, a.episodes, a.workers, 1)["wall_s"] for _ in range(a.repeats)]
    s = run_json(ROOT, SHARE, WEIGHTS, share, a.repeats)
    # The convolutions' self time under the profiler: each call takes ~100 us, the profiler's own cost ~1 us a call.
    policy_s = s["wall_timed_s"] - s["env_s"]
    conv_s = min(s["conv_s_profiled"], policy_s)
    floor = conv_s + s["env_s"]
    b = sorted(runs)[len(runs) // 2]  # the median: two workers side by side vary by about 10%
    print(f"{a.episodes} episodes, {a.workers} workers: one worker's {share} episodes in lockstep, "
          f"{s['steps']} environment steps, score {s['score']:.3f}")
    print(f"{'':<44} {'s':>7} {'before / this':>14}")
    print(f"{'before: one by one, all workers':<44} {b:7.2f}")
    print(f"{'now: lockstep, one worker (environment timed)':<44} {s['wall_timed_s']:7.2f} "
          f"{b / s['wall_timed_s']:13.1f}x")
    for k, v in (("  the environment", s["env_s"]), ("  the policy: network, sampler, Python", policy_s),
                 ("    of which the convolutions", conv_s)):
        print(f"{k:<44} {v:7.2f}")
    print(f"{'floor: convolutions + environment':<44} {floor:7.2f} {b / floor:13.1f}x")
    print(f"(the same share without the environment's timer, median of {a.repeats}: {s['wall_s']:.2f} s, "
          f"{b / s['wall_s']:.1f}x; before: median of {a.repeats})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
