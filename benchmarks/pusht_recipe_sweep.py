"""A documented, re-runnable recipe sweep for the PushT diffusion policies (issue 6): score against compute.

Each named run is a `PolicyTrainConfig` (book net unless stated) trained by `train_policy` in its own folder (the
checkpoint resumes an interrupted run), then measured:

* the validation noise-prediction MSE curve (history ``val_mse`` / ``ema_val_mse``, the fair cross-arm metric on
  one fixed draw) and the per-eigenmode error of the EMA policy (`train.per_mode_error`: error on the 3 largest
  modes of the Matérn Gram K and on the rest, relative to the target's variance in that mode; 1 = predicting 0);
* optionally the PushT score / success rate of the EMA policy (`pusht.evaluate`, DP's test seeds 100000+, DDIM
  with `--inference-steps`, 300 env steps).

One JSON per run (``<out>/<name>.json``): config, samples seen, wall time, samples/s, FLOPs per sample and total
(``torch.utils.flop_counter``: matmuls and convolutions, forward + backward), history, per-mode error, evaluation
(one entry per (sampler steps, episodes)); seeds other than 0 (``--seeds 0,1``) get ``<name>-s<seed>``.
A run whose JSON already has the requested evaluation is skipped, so rerunning the same command resumes the sweep.

Groups (``--runs``): ``cond`` = the conditioning question (white-mse, colored-mse, colored-cm, colored-cm-xi at the
book net, lr 1e-4); ``sweep`` = width x learning rate for white-mse (down_dims 16-32-64 / 32-64-128, lr 1e-4 / 1e-3)
plus the colored-cm arms at lr 1e-3; ``long`` = one longer white-mse run for score against compute. Run e.g.

    nice .venv/bin/python benchmarks/pusht_recipe_sweep.py --runs cond --episodes 20 --threads 1
    nice .venv/bin/python benchmarks/pusht_recipe_sweep.py --runs w32-lr1e-3,w16-lr1e-3 --episodes 20
    .venv/bin/python benchmarks/pusht_recipe_sweep.py --table      # print the table of all finished runs
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from bkediff_minimal.paths import artifact_root

STEPS = 800  # 800 x 256 = 205k samples (~9 epochs of 190 demonstrations): ~5 min for the book net on 1 thread
SMALL = dict(down_dims=(16, 32, 64), diffusion_step_embed_dim=16)
BOOK = dict(down_dims=(32, 64, 128), diffusion_step_embed_dim=32)

RUNS = {  # name: PolicyTrainConfig overrides of the book profile
    # the conditioning question (part 1): same net, lr, steps, seed; only the arm differs
    "white-mse": dict(arm="white-mse", **BOOK, steps=STEPS, lr=1e-4),
    "colored-mse": dict(arm="colored-mse", **BOOK, steps=STEPS, lr=1e-4),
    "colored-cm": dict(arm="colored-cm", **BOOK, steps=STEPS, lr=1e-4),
    "colored-cm-xi": dict(arm="colored-cm-xi", **BOOK, steps=STEPS, lr=1e-4),
    # width x learning rate for the standard DDPM arm (white-mse above is w32-lr1e-4)
    "w32-lr1e-3": dict(arm="white-mse", **BOOK, steps=STEPS, lr=1e-3),
    "w16-lr1e-4": dict(arm="white-mse", **SMALL, steps=STEPS, lr=1e-4),
    "w16-lr1e-3": dict(arm="white-mse", **SMALL, steps=STEPS, lr=1e-3),
    "colored-cm-lr1e-3": dict(arm="colored-cm", **BOOK, steps=STEPS, lr=1e-3),
    "colored-cm-xi-lr1e-3": dict(arm="colored-cm-xi", **BOOK, steps=STEPS, lr=1e-3),
    # score against compute: 3x the samples
    "long-w32-lr1e-3": dict(arm="white-mse", **BOOK, steps=3 * STEPS, lr=1e-3),
    "long-colored-cm-xi-lr1e-3": dict(arm="colored-cm-xi", **BOOK, steps=3 * STEPS, lr=1e-3),
    "long6-w32-lr1e-3": dict(arm="white-mse", **BOOK, steps=6 * STEPS, lr=1e-3),  # 1.2M samples
}
GROUPS = {
    "cond": ["white-mse", "colored-mse", "colored-cm", "colored-cm-xi"],
    "sweep": ["w32-lr1e-3", "w16-lr1e-4", "w16-lr1e-3", "colored-cm-lr1e-3", "colored-cm-xi-lr1e-3"],
    "long": ["long-w32-lr1e-3", "long-colored-cm-xi-lr1e-3", "long6-w32-lr1e-3"],
}


def flops_per_sample(policy) -> float:
    """Training FLOPs per sample (forward + backward of the U-Net; matmuls and convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    m = policy.model
    x, t, c = torch.randn(32, 16, 2), torch.randint(0, 100, (32,)), torch.randn(32, 10)
    with FlopCounterMode(display=False) as fc:
        (m(x, t, c) ** 2).mean().backward()
    m.zero_grad(set_to_none=True)
    return fc.get_total_flops() / 32


def run_one(name: str, out: Path, episodes: int, inference_steps: int, seed: int = 0) -> dict:
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
    from bkediff_minimal.pusht.policy import DiffusionPolicy, policy_factory
    from bkediff_minimal.pusht.train import PolicyTrainConfig, load_demonstrations, per_mode_error, train_policy

    tag = name if seed == 0 else f"{name}-s{seed}"  # one JSON and one run folder per (run, seed)
    path = out / f"{tag}.json"
    rec = json.loads(path.read_text()) if path.exists() else {}
    cfg = PolicyTrainConfig.for_profile("book", seed=seed, **RUNS[name])
    if rec.get("config") != json.loads(cfg.to_json()):
        rec = {}
    data = load_demonstrations(cfg.dataset)
    if "history" not in rec:
        r = train_policy(cfg, out / tag, data=data, show_progress=False, log=lambda s: print(s, flush=True))
        n_params = sum(p.numel() for p in r.policy.model.parameters())
        fps = flops_per_sample(DiffusionPolicy(cfg.policy_spec()))
        samples = r.step * cfg.batch_size
        rec = dict(name=tag, config=json.loads(cfg.to_json()), params=n_params, steps=r.step, samples=samples,
                   train_wall_s=r.wall_s, samples_per_s=samples / r.wall_s, flops_per_sample=fps,
                   train_flops=fps * samples, history=r.history, policy=str(r.policy_path),
                   modes=per_mode_error(r.policy, cfg, data), torch_threads=torch.get_num_threads(),
                   load_at_end=list(np.round(__import__("os").getloadavg(), 2)))
        path.write_text(json.dumps(rec, indent=1))
        h = r.history
        print(f"{name}: {samples} samples, {r.wall_s:.0f} s, val_mse {h['val_mse'][-1]:.4f}, ema_val_mse "
              f"{h['ema_val_mse'][-1]:.4f}, top3 rel {rec['modes']['rel_top3']:.3f}, rest "
              f"{rec['modes']['rel_rest']:.3f}", flush=True)
    key = f"eval_ddim{inference_steps}_{episodes}"
    if episodes > 0 and key not in rec:
        ecfg = PushTEvalConfig(n_episodes=episodes, max_steps=300, n_workers=1)
        t0 = time.perf_counter()
        res = evaluate(policy_factory(rec["policy"], "ddim", inference_steps), ecfg, desc=f"eval {name}")
        rec[key] = dict(mean_score=float(res["mean_score"]), success_rate=float(res["success_rate"]),
                        n_episodes=int(res["n_episodes"]), wall_s=time.perf_counter() - t0,
                        max_reward=[round(float(x), 4) for x in res["max_reward"]])
        path.write_text(json.dumps(rec, indent=1))
        print(f"{name}: score {res['mean_score']:.3f}, success {res['success_rate']:.2f} on {episodes} episodes "
              f"({rec[key]['wall_s']:.0f} s)", flush=True)
    return rec


def table(out: Path) -> str:
    rows = ["| run | arm | down_dims | lr | samples | MFLOP/sample | train TFLOP | wall s | samples/s | val_mse | "
            "ema_val_mse | rel err top3 | rel err rest | score | success |", "|" + "---|" * 15]
    for p in sorted(out.glob("*.json")):
        r = json.loads(p.read_text())
        c, h, m = r["config"], r["history"], r["modes"]
        evs = [v for k, v in r.items() if k.startswith("eval_")]
        ev = max(evs, key=lambda v: v["n_episodes"]) if evs else None  # the largest evaluation
        rows.append(f"| {r['name']} | {c['arm']} | {'-'.join(map(str, c['down_dims']))} | {c['lr']:g} | "
                    f"{r['samples']} | {r['flops_per_sample'] / 1e6:.1f} | {r['train_flops'] / 1e12:.1f} | "
                    f"{r['train_wall_s']:.0f} | {r['samples_per_s']:.0f} | {h['val_mse'][-1]:.4f} | "
                    f"{h['ema_val_mse'][-1]:.4f} | {m['rel_top3']:.3f} | {m['rel_rest']:.3f} | "
                    + (f"{ev['mean_score']:.3f} | {ev['success_rate']:.2f} ({ev['n_episodes']}) |"
                       if ev else "- | - |"))
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", default="cond", help=f"comma list of run names or groups {sorted(GROUPS)}; "
                    f"runs: {', '.join(RUNS)}")
    ap.add_argument("--out", default=str(artifact_root() / "pusht_recipe_sweep"))
    ap.add_argument("--episodes", type=int, default=20, help="evaluation episodes per run (0 = none)")
    ap.add_argument("--inference-steps", type=int, default=10, help="DDIM steps for the evaluation")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seeds", default="0", help="comma list of training seeds (default 0)")
    ap.add_argument("--table", action="store_true", help="only print the table of finished runs")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.table:
        print(table(out))
        return 0
    torch.set_num_threads(a.threads)
    names = []
    for tok in a.runs.split(","):
        tok = tok.strip()
        if tok in GROUPS:
            names += GROUPS[tok]
        elif tok in RUNS:
            names.append(tok)
        else:
            raise SystemExit(f"--runs: unknown run or group {tok!r}; groups {sorted(GROUPS)}, runs {list(RUNS)}")
    for seed in [int(x) for x in a.seeds.split(",")]:
        for n in names:
            run_one(n, out, a.episodes, a.inference_steps, seed=seed)
    print(table(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
