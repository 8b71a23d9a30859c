"""Vision PushT speed, in one run: training throughput of the image policies and lockstep evaluation.

    python benchmarks/vision_throughput.py [--threads 2] [--steps 8] [--eval-episodes 50] [--skip-eval]

1. Training throughput (samples/s) of one optimizer step (`DiffusionPolicy.compute_loss`, AdamW) at batch 64 for
   the state policy and the image policies (small CNN and ResNet-18, 84-pixel crops, two frames per sample), the
   U-Net of the ``full`` image profile; each as a share of this CPU's measured matmul peak
   (`experiments.flops.matmul_peak_gflops`, FLOPs from `study.training_flops_per_sample`); the encoders'
   channels-last layout against the default one, and bf16 autocast where the CPU has bf16 instructions.
2. The small CNN's widths and strides (the variants the default was chosen from).
3. Lockstep evaluation from the command users run: ``pusht-policy-eval`` of the shipped white-MSE state policy,
   ``--batch 1`` against ``--batch 25`` on 2 workers, wall time and the mean score of each (batching changes only
   the rounding of the batched network, so the scores agree to about 1e-3).

Prints a table per part; the medians are over ``--steps`` timed steps after two warm-up steps.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def _step_time(policy, batch: int, steps: int, channels_last: bool = True, bf16: bool = False) -> float:
    from bkediff_minimal.losses import mse_loss
    from bkediff_minimal.pusht.observations import FrameHistory

    spec = policy.spec
    g = torch.Generator().manual_seed(0)
    x0 = torch.rand(batch, spec.pred_horizon, 2, generator=g) * 2 - 1
    t = torch.randint(0, spec.num_train_timesteps, (batch,), generator=g)
    eta = torch.randn(batch, spec.pred_horizon, 2, generator=g)
    if policy.image:
        obs = FrameHistory(torch.randint(0, 256, (batch, spec.obs_horizon, 3, spec.crop_size, spec.crop_size),
                                         dtype=torch.uint8, generator=g), torch.rand(batch, spec.obs_horizon, 2))
        if not channels_last:  # the layout `ImageConditionedUnet.encode` asks for, undone for the comparison
            enc = policy.model.encoder
            orig = enc.forward
            enc.forward = lambda z: orig(z.contiguous())
    else:
        obs = torch.rand(batch, spec.obs_horizon, 5)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    times = []
    for k in range(steps + 2):
        t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = policy.compute_loss(x0, obs, t, eta, mse_loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if k >= 2:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def training(threads: int, steps: int) -> list[dict]:
    from bkediff_minimal.experiments.flops import matmul_peak_gflops
    from bkediff_minimal.experiments.machine import machine_description
    from bkediff_minimal.pusht.policy import DiffusionPolicy
    from bkediff_minimal.pusht.study import training_flops_per_sample
    from bkediff_minimal.pusht.train import PolicyTrainConfig

    torch.set_num_threads(threads)
    peak = matmul_peak_gflops()
    rows = []
    image = PolicyTrainConfig.for_profile("full", obs="image").policy_spec()
    cases = [("state (full U-Net)", PolicyTrainConfig.for_profile("full").policy_spec(), {}),
             ("state (image profile's U-Net)", dataclasses.replace(image, obs="state"), {}),
             ("small CNN", image, {}),
             ("small CNN, default layout", image, {"channels_last": False}),
             ("ResNet-18", dataclasses.replace(image, encoder="resnet18"), {})]
    bf16 = "avx512_bf16" in machine_description()["cpu_flags"]  # bf16 instructions, else autocast only emulates
    if bf16:
        cases.append(("small CNN, bf16 autocast", image, {"bf16": True}))
    for name, spec, kw in cases:
        torch.manual_seed(0)
        policy = DiffusionPolicy(spec).train()
        dt = _step_time(policy, 64, steps, **kw)
        flops = training_flops_per_sample(policy)
        rows.append(dict(case=name, samples_per_s=64 / dt, ms_per_step=1000 * dt, gflop_per_sample=flops / 1e9,
                         share_of_peak=flops * 64 / dt / (peak * 1e9),
                         params=sum(p.numel() for p in policy.parameters())))
    print(f"training, batch 64, {threads} threads; matmul peak {peak:.1f} GFLOP/s; bf16 autocast "
          + ("measured" if bf16 else "not measured (no AVX-512 bf16 on this CPU)"))
    print(f"{'case':34s} {'params':>10s} {'samples/s':>10s} {'ms/step':>8s} {'GFLOP/sample':>13s} {'of peak':>8s}")
    for r in rows:
        print(f"{r['case']:34s} {r['params']:10d} {r['samples_per_s']:10.0f} {r['ms_per_step']:8.0f} "
              f"{r['gflop_per_sample']:13.3f} {r['share_of_peak']:8.1%}")
    base = rows[1]["samples_per_s"]
    print("cost per sample relative to the state policy of the same U-Net: "
          + ", ".join(f"{r['case']} {base / r['samples_per_s']:.1f}x" for r in rows[2:]))
    return rows


def small_cnn_variants(threads: int, steps: int) -> None:
    from bkediff_minimal.nets.vision import SmallCNNEncoder
    from bkediff_minimal.pusht.policy import DiffusionPolicy
    from bkediff_minimal.pusht.train import PolicyTrainConfig

    torch.set_num_threads(threads)
    spec = PolicyTrainConfig.for_profile("full", obs="image").policy_spec()
    print(f"\nsmall CNN variants, batch 64, {threads} threads")
    for widths, strides in [((16, 32, 64, 64), (2, 2, 2, 1)), ((32, 64, 64, 64), (2, 2, 2, 1)),
                            ((32, 64, 64, 64), (2, 2, 1, 1)), ((16, 32, 32, 64), (2, 2, 1, 1))]:
        torch.manual_seed(0)
        policy = DiffusionPolicy(spec).train()
        policy.model.encoder = SmallCNNEncoder(spec.feature_dim, widths=widths, strides=strides)
        dt = _step_time(policy, 64, steps)
        n = sum(p.numel() for p in policy.model.encoder.parameters())
        print(f"  widths {widths} strides {strides}: {n:7d} encoder parameters, {64 / dt:5.0f} samples/s")


def evaluation(episodes: int) -> None:
    weights = ROOT / "results" / "pusht" / "weights" / "white-mse.pt"
    print(f"\npusht-policy-eval of {weights.relative_to(ROOT)} (state), {episodes} episodes, 2 workers, DDIM-10")
    out = {}
    for batch in (1, 25):
        cmd = [sys.executable, "-m", "bkediff_minimal", "pusht-policy-eval", "--policy", str(weights), "--episodes",
               str(episodes), "--workers", "2", "--sampler", "ddim", "--inference-steps", "10", "--batch",
               str(batch)]
        t0 = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True, env={"BKEDIFF_PROGRESS": "0",
                                                                      **__import__("os").environ}, check=True)
        wall = time.perf_counter() - t0
        out[batch] = json.loads(res.stdout)
        print(f"  --batch {batch:2d}: {wall:6.1f} s (the command, start to end), mean score "
              f"{out[batch]['mean_score']:.4f}")
    d = [a - b for a, b in zip(out[1]["max_reward"], out[25]["max_reward"])]
    print(f"  score difference batch 1 - batch 25: mean {statistics.mean(d):+.4f}, episodes that differ "
          f"{sum(abs(x) > 1e-4 for x in d)} of {len(d)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--skip-eval", action="store_true")
    a = ap.parse_args()
    training(a.threads, a.steps)
    small_cnn_variants(a.threads, a.steps)
    if not a.skip_eval:
        evaluation(a.eval_episodes)


if __name__ == "__main__":
    main()
