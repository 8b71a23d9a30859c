"""Would the residual diagnostics along rollouts run faster batched across episodes? Cost per chunk against chunks
per call, one run.

    python benchmarks/pusht_residual_batch.py [--sizes 38 76 152] [--repeats 3] [--threads 1]

The diagnostics of a live unit (`pusht.diagnostics.episode_residuals`, chapters 11 and 12) evaluate the Kolmogorov
residuals at every policy call of one episode in one batch: about 38 chunks for 300 steps of 8 actions. Batching
several episodes into one call would only pay if a call of more chunks cost less per chunk. This script times
`diagnostics.residuals_at` on the shipped white-MSE policy (the book's settings: diffusion steps 10 and 50, 4
Hutchinson probes, the forward residual too) for synthetic chunks in env units, `--sizes` chunks per call, after
one warm-up call, and prints the median seconds per call and milliseconds per chunk with the machine's load.

Measured on the project's 2-core VM, one thread, load 0.4-0.8 (two runs: 19-152 chunks with 3 repeats, then 38 and
304 with 2):

| chunks per call | s per call | ms per chunk |
|---|---|---|
| 19 | 1.67 | 88.0 |
| 38 (one episode) | 2.36-2.42 | 62.0-63.8 |
| 76 | 3.69 | 48.6 |
| 152 (four episodes) | 6.45 | 42.5 |
| 304 (eight episodes) | 11.60 | 38.2 |

So four episodes per call cost 1.46x less per chunk than one, and eight 1.67x less. Batching across episodes needs each
episode's own Hutchinson probes per row (today's `residual.trace_C_hessian` shares one set of probes across the
batch) for the results to match the episode-by-episode ones.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bkediff_minimal.pusht import diagnostics  # noqa: E402
from bkediff_minimal.pusht.policy import load_policy  # noqa: E402


def inputs(m: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """`m` observation histories (m, 2, 5) and action chunks (m, 16, 2) in env units."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(100, 400, size=(m, 2, 5))
    obs[..., 4] = rng.uniform(0, 2 * np.pi, size=(m, 2))
    return obs, rng.uniform(100, 400, size=(m, 16, 2))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[38, 76, 152], help="chunks per call (each >= 1)")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per size (>= 1)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (>= 1)")
    a = p.parse_args(argv)
    for name, v in (("--repeats", a.repeats), ("--threads", a.threads), ("--sizes", min(a.sizes))):
        if v < 1:
            p.error(f"argument {name}: {v} (expected >= 1)")
    torch.set_num_threads(a.threads)
    policy = load_policy(ROOT / "results" / "pusht" / "weights" / "white-mse.pt")
    print(f"residuals_at, white-MSE policy, steps (10, 50), 4 probes, forward residual; {a.threads} thread(s); "
          f"load average {os.getloadavg()[0]:.1f}")
    print("| chunks per call | s per call (median) | ms per chunk |")
    print("|---|---|---|")
    for m in a.sizes:
        obs, chunks = inputs(m)
        times = []
        for k in range(a.repeats + 1):  # the first call warms up and is not counted
            t0 = time.perf_counter()
            diagnostics.residuals_at(policy, obs, chunks, steps=(10, 50), probes=4, seed=0, batch=m)
            if k:
                times.append(time.perf_counter() - t0)
        s = statistics.median(times)
        print(f"| {m} | {s:.2f} | {1e3 * s / m:.1f} |")
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
