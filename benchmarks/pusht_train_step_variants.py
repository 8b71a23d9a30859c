"""What raises PushT training throughput on the CPU? The book network's training step in several variants, one run.

    python benchmarks/pusht_train_step_variants.py [--steps 20] [--threads 1] [--profile] [--variants ...]

Each variant times the same step (U-Net forward on a noised batch, MSE on the noise, backward, AdamW) of the `book`
network (1.0M parameters, t_p 16, action dim 2, condition 10) after a few warm-up steps, and prints samples per
second, the fraction of the float32 matmul peak it reaches (FLOPs per sample counted by
``torch.utils.flop_counter.FlopCounterMode``: matmuls and convolutions) and the ratio to the baseline:

- ``eager``: the training step as `pusht.train` runs it (batch 256, float32) -- the baseline;
- ``batch 128`` / ``batch 512``: other batch sizes (the learning rate would scale with them; the step's cost does not
  depend on it);
- ``bf16 autocast``: the forward in bfloat16 (`torch.autocast('cpu')`; oneDNN uses AMX/AVX-512-BF16 where the
  CPU has them), loss and optimizer in float32 -- other numerics;
- ``compiled``: ``torch.compile`` of the network (inductor's C++ kernels fuse GroupNorm, Mish and FiLM; the
  compile time is printed separately and not counted);
- ``inference mode``: no gradient at all (what one evaluation call of the same batch costs, for scale).

``--profile`` also prints the torch profiler's operators of the baseline step by self CPU time. Timings depend on
what else runs on the machine: compare variants of one run, and quote the load average printed with them.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import os
import sys
import time

import torch

from bkediff_minimal.experiments.flops import count_flops, matmul_peak_gflops
from bkediff_minimal.training import adamw

VARIANTS = ("eager", "batch 128", "batch 512", "bf16 autocast", "compiled", "inference mode")


def _setup(batch: int):
    from bkediff_minimal.pusht.policy import DiffusionPolicy
    from bkediff_minimal.pusht.train import PolicyTrainConfig

    torch.manual_seed(0)
    cfg = PolicyTrainConfig.for_profile("full", arm="white-mse")  # the 1.0M-parameter net
    policy = DiffusionPolicy(cfg.policy_spec())
    net = copy.deepcopy(policy.model)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(batch, cfg.pred_horizon, 2, generator=g)
    cond = torch.randn(batch, cfg.obs_horizon * 5, generator=g)
    t = torch.randint(0, cfg.num_train_timesteps, (batch,), generator=g)
    return net, x, t, cond


def _step_fn(variant: str, batch: int):
    net, x, t, cond = _setup(batch)
    opt = adamw(net.parameters(), lr=1e-3, betas=(0.95, 0.999), weight_decay=1e-6)  # as pusht.train
    model = net
    compile_s = 0.0
    if variant == "compiled":
        model = torch.compile(net, dynamic=False)
    autocast = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if variant == "bf16 autocast" \
        else contextlib.nullcontext

    def step():
        if variant == "inference mode":
            with torch.inference_mode():
                model(x, t, cond)
            return
        with autocast():
            out = model(x, t, cond)
        loss = ((out.float() - x) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    if variant == "compiled":
        t0 = time.perf_counter()
        step()
        compile_s = time.perf_counter() - t0
    return net, x, t, cond, step, compile_s


def flops_per_sample(net, x, t, cond) -> float:
    flops = count_flops(lambda: ((net(x, t, cond) - x) ** 2).mean().backward())
    net.zero_grad(set_to_none=True)
    return flops / len(x)


def time_variant(variant: str, steps: int) -> dict:
    batch = {"batch 128": 128, "batch 512": 512}.get(variant, 256)
    net, x, t, cond, step, compile_s = _step_fn(variant, batch)
    for _ in range(3):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    dt = (time.perf_counter() - t0) / steps
    return {"variant": variant, "batch": batch, "ms_per_step": 1e3 * dt, "samples_per_s": batch / dt,
            "compile_s": compile_s}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20, help="timed steps per variant (>= 1)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (>= 1)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--profile", action="store_true", help="also print the profiler's table of the baseline step")
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error(f"argument --steps: {a.steps} (expected >= 1)")
    if a.threads < 1:
        p.error(f"argument --threads: {a.threads} (expected >= 1)")
    torch.set_num_threads(a.threads)
    peak = matmul_peak_gflops()
    net, x, t, cond = _setup(256)
    fps = flops_per_sample(net, x, t, cond)
    print(f"book network, {a.threads} torch thread(s); matmul peak {peak:.0f} GFLOPS; {fps / 1e6:.1f} MFLOP per "
          f"training sample; load average {os.getloadavg()[0]:.1f}")
    rows = [time_variant(v, a.steps) for v in a.variants]
    base = next((r for r in rows if r["variant"] == "eager"), rows[0])
    print("| variant | batch | ms/step | samples/s | share of peak | vs eager | compile s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        share = "-" if r["variant"] == "inference mode" else f"{100 * r['samples_per_s'] * fps / (peak * 1e9):.0f}%"
        print(f"| {r['variant']} | {r['batch']} | {r['ms_per_step']:.1f} | {r['samples_per_s']:.0f} | {share} | "
              f"{r['samples_per_s'] / base['samples_per_s']:.2f}x | {r['compile_s']:.0f} |")
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    if a.profile:
        from torch.profiler import ProfilerActivity, profile

        *_, step, _ = _step_fn("eager", 256)
        step()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(5):
                step()
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))
    return 0


if __name__ == "__main__":
    sys.exit(main())
