"""Would a faster denoiser buy the live PushT run its score? An MLP in place of the U-Net, same recipe otherwise.

The live run of chapter 11 has minutes, and the 1M-parameter ConditionalUnet1D trains at about 1,000-1,350 samples/s
on one core (33 small 1-D convolutions per call: overhead-bound, ~30% of the matmul peak). A residual MLP over the
flattened 16 x 2 chunk (FiLM on the step embedding and the observation history, as the U-Net's conditioning) runs
its matmuls near the peak, so it sees several times the samples in the same minutes. This script trains the book
recipe (white-MSE, lr 1e-3, batch 256, the shipped demonstrations, seed 0) with that MLP in the policy's place and
scores its EMA weights on Diffusion Policy's 50 test seeds (deterministic DDIM-10), for a budget of optimizer steps:

    nice .venv/bin/python benchmarks/pusht_mlp_denoiser.py --width 256 --depth 4 --steps 4800
    nice .venv/bin/python benchmarks/pusht_mlp_denoiser.py --width 512 --depth 2 --steps 4800

Measured on the project's 2-core VM (one thread each, the two runs side by side), 4,800 steps = 1.23M samples, the
budget at which the U-Net reached 0.764 (`benchmarks/pusht_recipe_sweep.py`, run long6-w32-lr1e-3; its EMA
validation MSE 0.0244):

| denoiser | parameters | samples/s | EMA validation MSE | score (50 episodes) |
|---|---|---|---|---|
| MLP 256 x 4 | 0.75M | 8,418 | 0.0394 | 0.135 |
| MLP 512 x 2 | 1.31M | 6,273 | 0.0378 | 0.187 |

6-8x the samples per second, but per sample the MLP learns far less: its validation error after 1.23M samples is
the U-Net's after about 0.3M, and its score stays at the random policy's level. The temporal convolutions are
what makes the U-Net sample-efficient on action chunks; the faster network does not trade back into score, so the
live run keeps the U-Net. The network is defined here, not in the library: nothing else uses it.
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bkediff_minimal.pusht.policy as policy_module  # noqa: E402
from bkediff_minimal.nets.conditional_unet1d import SinusoidalPosEmb  # noqa: E402


class MLPDenoiser(nn.Module):
    """eta_hat(x_t, t, obs) for a (B, T, C) chunk: a residual MLP on the flattened chunk, FiLM-conditioned on
    [step embedding, observation history] in every block (the U-Net's conditioning, without its convolutions)."""

    def __init__(self, input_dim: int, global_cond_dim: int, horizon: int = 16, width: int = 256, depth: int = 4,
                 step_dim: int = 64):
        super().__init__()
        self.T, self.C = horizon, input_dim
        self.step = nn.Sequential(SinusoidalPosEmb(step_dim), nn.Linear(step_dim, 4 * step_dim), nn.Mish(),
                                  nn.Linear(4 * step_dim, step_dim))
        cond = step_dim + global_cond_dim
        self.inp = nn.Linear(horizon * input_dim + cond, width)
        self.blocks = nn.ModuleList(nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.Mish(),
                                                  nn.Linear(width, width)) for _ in range(depth))
        self.film = nn.ModuleList(nn.Linear(cond, 2 * width) for _ in range(depth))
        self.out = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, horizon * input_dim))

    def forward(self, x: torch.Tensor, t, global_cond: torch.Tensor) -> torch.Tensor:
        B = x.shape[0]
        t = torch.as_tensor(t, dtype=torch.float32)
        t = (t[None] if t.ndim == 0 else t).expand(B)
        c = torch.cat([self.step(t), global_cond], -1)
        h = self.inp(torch.cat([x.reshape(B, -1), c], -1))
        for block, film in zip(self.blocks, self.film):
            scale, bias = film(c).chunk(2, -1)
            h = h + block(h * (1 + scale) + bias)
        return self.out(h).reshape(B, self.T, self.C)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--depth", type=int, default=4)
    ap.add_argument("--steps", type=int, default=4800, help="optimizer steps of batch 256 (4800 = 1.23M samples)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--out", default="_artifacts/pusht_mlp_denoiser", help="work folder (one run per setting)")
    a = ap.parse_args(argv)
    for name, v, lo in (("--width", a.width, 8), ("--depth", a.depth, 1), ("--steps", a.steps, 1),
                        ("--episodes", a.episodes, 1)):
        if v < lo:
            ap.error(f"{name} must be >= {lo}, got {v}")
    torch.set_num_threads(1)
    # the policy builds its network by this name: the MLP takes the U-Net's place for this process only
    policy_module.ConditionalUnet1D = lambda input_dim, global_cond_dim, **_: MLPDenoiser(
        input_dim, global_cond_dim, width=a.width, depth=a.depth)

    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
    from bkediff_minimal.pusht.policy import DiffusionPolicy
    from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy

    cfg = PolicyTrainConfig.for_profile("book", arm="white-mse", steps=a.steps, lr=1e-3, warmup_steps=100,
                                        batch_size=256, sampler="ddim", num_inference_steps=10,
                                        down_dims=(32, 64, 128), diffusion_step_embed_dim=32)
    work = Path(a.out) / f"w{a.width}-d{a.depth}-steps{a.steps}"
    r = train_policy(cfg, work, show_progress=True)
    params = sum(p.numel() for p in r.policy.model.parameters())
    t0 = time.perf_counter()
    ev = evaluate(functools.partial(DiffusionPolicy.load, str(work / "policy.pt")),
                  PushTEvalConfig(n_episodes=a.episodes, n_workers=1, batch_size=a.episodes))
    out = dict(width=a.width, depth=a.depth, params=params, steps=a.steps, samples=a.steps * 256,
               train_wall_s=r.wall_s, samples_per_s=r.samples_per_s, ema_val_mse=r.history["ema_val_mse"][-1],
               score=ev["mean_score"], success_rate=ev["success_rate"], n_episodes=a.episodes,
               eval_wall_s=time.perf_counter() - t0)
    (work / "result.json").write_text(json.dumps(out, indent=1))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
