"""Simulated time steps per second of the CONWIP line (SimPy), e.g.:

    .venv/bin/python benchmarks/conwip_bench.py --steps 500000      # the paper's 500,000 steps
"""
import argparse
import time

from bkediff_minimal.conwip.line import LineConfig, simulate_line

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    t0 = time.perf_counter()
    tr = simulate_line(LineConfig(), a.steps, a.seed)
    dt = time.perf_counter() - t0
    print(f"{a.steps} steps in {dt:.2f} s: {a.steps / dt:,.0f} steps/s; throughput {tr.throughput:.4f} jobs/step; "
          f"{len(tr.jobs.arrival):,} jobs")
