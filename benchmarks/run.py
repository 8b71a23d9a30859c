"""Micro-benchmarks of the three substitutions and the residual, on this machine's CPU.

    .venv/bin/python benchmarks/run.py [--threads 1 2] [--repeats 5] [--exact-trace]

Measures: the machine's float32 matmul GFLOPS; the Cameron-Martin loss against the MSE (forward + backward,
batch 256, t_p = 16, two channels) and their ratio; the Kolmogorov residual for a batch of 64 chunks (16 x 2) with
a ~4M-parameter ConditionalUnet1D (Hutchinson, 4 colored Rademacher probes; the exact trace with --exact-trace);
100 DDPM steps and 10 DDIM steps for one chunk with the same network. Prints a table and writes
``_artifacts/benchmarks.json``. Timings are medians over `repeats`; on a shared machine they vary a lot, so the
report records the load average next to them.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bkediff_minimal.diffusion import NoiseSchedule, ddim_sample, ddpm_sample  # noqa: E402
from bkediff_minimal.losses import cameron_martin_loss, mse_loss  # noqa: E402
from bkediff_minimal.nets import ConditionalUnet1D, count_parameters  # noqa: E402
from bkediff_minimal.noise import ColoredNoise  # noqa: E402
from bkediff_minimal.paths import artifact_root  # noqa: E402
from bkediff_minimal.residual import continuous_eps, kolmogorov_residual  # noqa: E402


def timeit(fn, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def matmul_gflops(n: int = 1024, repeats: int = 5) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    return 2 * n**3 / timeit(lambda: a @ b, repeats) / 1e9


def loss_times(repeats: int) -> dict:
    noise = ColoredNoise(16)
    eta = noise.sample((256, 16, 2))
    base = torch.randn(256, 16, 2)

    def step(loss):
        def run():
            for _ in range(20):  # one call is ~tens of microseconds: time 20
                eh = base.clone().requires_grad_(True)
                loss(eh).backward()
        return run

    t_mse = timeit(step(lambda eh: mse_loss(eh, eta)), repeats) / 20
    t_cm = timeit(step(lambda eh: cameron_martin_loss(eh, eta, noise)), repeats) / 20
    return {"mse_fwd_bwd_ms": 1e3 * t_mse, "cm_fwd_bwd_ms": 1e3 * t_cm, "cm_over_mse": t_cm / t_mse}


def network():
    torch.manual_seed(0)
    return ConditionalUnet1D(2, 10, 64, (64, 128, 256), kernel_size=5).eval()


def residual_times(repeats: int, exact: bool) -> dict:
    net, sch, noise = network(), NoiseSchedule(), ColoredNoise(16)
    cond = torch.randn(64, 10)
    x, s = torch.randn(64, 16, 2), sch.s[torch.randint(1, 99, (64,))].float()
    eps_s = continuous_eps(net, sch, cond)
    out = {"residual_hutchinson4_batch64_s": timeit(
        lambda: kolmogorov_residual(eps_s, x, s, noise, probes="rademacher", n_probes=4), repeats, warmup=1)}
    if exact:
        out["residual_exact_batch64_s"] = timeit(
            lambda: kolmogorov_residual(eps_s, x, s, noise, probes="exact", chunk=8), 1, warmup=0)
    with torch.no_grad():
        out["forward_batch64_ms"] = 1e3 * timeit(lambda: net(x, torch.zeros(64), cond), repeats)
    return out


def sampler_times(repeats: int) -> dict:
    net, sch, noise = network(), NoiseSchedule(), ColoredNoise(16)
    cond = torch.randn(1, 10)
    return {
        "n_params": count_parameters(net),
        "ddpm100_one_chunk_s": timeit(lambda: ddpm_sample(net, (1, 16, 2), noise, sch, cond=cond), repeats),
        "ddim10_one_chunk_s": timeit(lambda: ddim_sample(net, (1, 16, 2), noise, sch, cond=cond,
                                                         num_inference_steps=10), repeats),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch intra-op thread counts to time")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--exact-trace", action="store_true", help="also time the exact (t_p d directions) trace")
    args = ap.parse_args(argv)
    if args.repeats < 1 or any(t < 1 for t in args.threads):
        ap.error("--repeats and --threads must be >= 1")
    results = {"machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "torch": torch.__version__,
                           "loadavg_start": os.getloadavg()}, "runs": {}}
    for th in args.threads:
        torch.set_num_threads(th)
        r = {"matmul_gflops": matmul_gflops(repeats=args.repeats)}
        r.update(loss_times(args.repeats))
        r.update(residual_times(args.repeats, args.exact_trace))
        r.update(sampler_times(args.repeats))
        results["runs"][f"threads={th}"] = r
    results["machine"]["loadavg_end"] = os.getloadavg()
    keys = list(next(iter(results["runs"].values())))
    cols = list(results["runs"])
    print(f"{'quantity':34s}" + "".join(f"{c:>14s}" for c in cols))
    for k in keys:
        print(f"{k:34s}" + "".join(f"{results['runs'][c][k]:14.4g}" for c in cols))
    print("load average (1, 5, 15 min) at start / end:", results["machine"]["loadavg_start"],
          results["machine"]["loadavg_end"])
    out = artifact_root() / "benchmarks.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1))
    print("wrote", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
