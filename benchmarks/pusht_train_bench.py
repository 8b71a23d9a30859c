"""Compute budget of PushT policy training on this machine: matmul peak, FLOPs per sample, throughput.

    .venv/bin/python benchmarks/pusht_train_bench.py [--threads 1 2] [--steps 20] [--batch 256] [--json out.json]

Prints, per torch thread count:
* the float32 matmul peak (GFLOPS) of a square n x n matmul (2 n^3 FLOPs), best of a few repeats;
* for 3 widths of the ConditionalUnet1D (input 16 x 2, global condition 10): parameters, FLOPs per training sample
  (forward + backward, counted by ``torch.utils.flop_counter.FlopCounterMode``: matmuls and convolutions only),
  training samples per second of the real training step (q_sample, U-Net, MSE loss, backward, AdamW, EMA), and
  the fraction of the matmul peak that reaches.
Timings depend on what else runs on the machine: say so when quoting them.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import sys
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from bkediff_minimal.diffusion import NoiseSchedule, q_sample
from bkediff_minimal.losses import mse_loss
from bkediff_minimal.nets import ConditionalUnet1D, count_parameters
from bkediff_minimal.noise import WhiteNoise
from bkediff_minimal.pusht.study import matmul_peak_gflops
from bkediff_minimal.pusht.train import ema_update
from bkediff_minimal.training import adamw

WIDTHS = [((16, 32, 64), 16), ((32, 64, 128), 32), ((64, 128, 256), 64)]


def flops_per_sample(model: torch.nn.Module, batch: int = 32) -> float:
    x, t, c = torch.randn(batch, 16, 2), torch.randint(0, 100, (batch,)), torch.randn(batch, 10)
    with FlopCounterMode(display=False) as fc:
        mse_loss(model(x, t, c), x).backward()
    model.zero_grad(set_to_none=True)
    return fc.get_total_flops() / batch


def train_samples_per_s(model: torch.nn.Module, batch: int = 256, steps: int = 20, warmup: int = 3) -> float:
    noise, sched = WhiteNoise(16), NoiseSchedule(100)
    ema = copy.deepcopy(model).requires_grad_(False)
    opt = adamw(model.parameters(), lr=1e-4, weight_decay=1e-6)  # as pusht.train
    x0, cond = torch.rand(batch, 16, 2) * 2 - 1, torch.rand(batch, 10) * 2 - 1
    for k in range(warmup + steps):
        if k == warmup:
            t0 = time.perf_counter()
        t = torch.randint(0, 100, (batch,))
        xt, eta = q_sample(x0, t, noise, sched)
        loss = mse_loss(model(xt, t, cond), eta)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        ema_update(ema, model, 0.99)
    return steps * batch / (time.perf_counter() - t0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"torch {torch.__version__}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {load:.1f} at start")
    rows = []
    for nt in a.threads:
        torch.set_num_threads(nt)
        peak = matmul_peak_gflops()
        print(f"\nthreads={nt}: matmul peak {peak:.1f} GFLOPS (float32, 1024^2)")
        print(f"{'down_dims':>16} {'embed':>5} {'params':>9} {'MFLOP/sample':>12} {'samples/s':>9} {'% peak':>7}")
        for dd, emb in WIDTHS:
            torch.manual_seed(0)
            m = ConditionalUnet1D(2, 10, diffusion_step_embed_dim=emb, down_dims=dd)
            f = flops_per_sample(m)
            sps = train_samples_per_s(m, a.batch, a.steps)
            frac = sps * f / (peak * 1e9)
            rows.append(dict(threads=nt, down_dims=list(dd), embed=emb, params=count_parameters(m),
                             flops_per_sample=f, samples_per_s=sps, peak_gflops=peak, fraction_of_peak=frac))
            print(f"{str(dd):>16} {emb:>5} {count_parameters(m):>9,} {f / 1e6:>12.1f} {sps:>9.0f} {100 * frac:>6.1f}%")
    load_end = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nload average {load_end:.1f} at end (other processes share the cores: timings are lower bounds)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(dict(rows=rows, load_start=load, load_end=load_end, torch=torch.__version__), fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
