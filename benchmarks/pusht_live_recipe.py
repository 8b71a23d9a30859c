"""Which recipe trains the book's live white-MSE policy best in six minutes of one core? Net width and batch size.

    python benchmarks/pusht_live_recipe.py [--runs w32-b256-410k,w32-b64-340k] [--jobs 2] [--table]

Each run trains the white-MSE policy (lr 1e-3 and seed 0 unless it says otherwise, 100 warm-up steps, the cosine
schedule and power-law EMA of `pusht.train`) from scratch for a fixed number of samples at one batch size, on one
torch thread, then scores its EMA weights on 50 episodes of Diffusion Policy's test seeds (300 steps) with
both of the study's samplers (DDIM-10 with eta 1, the headline, and eta 0), in lockstep batches as the book does.
``--jobs 2`` runs two at once, one per core, as the book trains its two live policies; samples per second are
measured that way. One JSON per run under ``_artifacts/benchmarks/pusht_live_recipe/``; a finished run is not
trained again, so the same command resumes. ``--table`` prints what is there.

Runs: ``w<width>-b<batch>-<samples>[-lr<lr>][-s<seed>]``: the book net (down_dims 32-64-128) or the
0.27M-parameter one (16-32-64), batch 256, 128 or 64, for about six minutes of one core (the samples that buys) or
700k samples. A score on 50 episodes has a standard error of about 0.04: compare runs, not digits.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

W32 = dict(down_dims=(32, 64, 128), diffusion_step_embed_dim=32)  # the book net, 1.0M parameters
W16 = dict(down_dims=(16, 32, 64), diffusion_step_embed_dim=16)  # 0.27M parameters, about twice the samples/s
RUNS = {  # name: (net, batch size, optimizer steps); about 6 minutes of one core each unless the name says 700k
    "w32-b256-410k": (W32, 256, 1600),  # the book's recipe before this comparison
    "w32-b128-430k": (W32, 128, 3340),
    "w32-b64-340k": (W32, 64, 5340),
    "w16-b128-830k": (W16, 128, 6500),
    "w16-b64-580k": (W16, 64, 9000),
    "w16-b256-690k": (W16, 256, 2700),  # about 4 minutes
    "w32-b256-700k": (W32, 256, 2730),  # about 8 minutes
    "w32-b128-700k": (W32, 128, 5460),  # about 10 minutes
    # the book's recipe at higher learning rates (a fourth field: lr; 1e-3 otherwise)
    "w16-b128-830k-lr2e-3": (W16, 128, 6500, 2e-3),
    "w16-b128-830k-lr3e-3": (W16, 128, 6500, 3e-3),
    "w16-b128-770k-lr5e-3": (W16, 128, 6000, 5e-3),  # 6,000 steps: under six minutes side by side
    "w16-b128-770k-lr1e-2": (W16, 128, 6000, 1e-2),
    # a second seed (a fifth field; 0 otherwise) of the book's recipe at lr 1e-3 and at 3e-3
    "w16-b128-830k-s1": (W16, 128, 6500, 1e-3, 1),
    "w16-b128-830k-lr3e-3-s1": (W16, 128, 6500, 3e-3, 1),
    # 500 steps fewer: the live run at 6,000 steps, both seeds
    "w16-b128-770k": (W16, 128, 6000),
    "w16-b128-770k-s1": (W16, 128, 6000, 1e-3, 1),
}
SAMPLERS = {"ddim10-eta1": 1.0, "ddim10": 0.0}


def out_dir() -> Path:
    from bkediff_minimal.paths import artifact_root

    return artifact_root() / "benchmarks" / "pusht_live_recipe"


def run_one(name: str) -> dict:
    import torch

    torch.set_num_threads(1)
    from bkediff_minimal.experiments.artifacts import atomic_write_text
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
    from bkediff_minimal.pusht.policy import policy_factory
    from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy

    path = out_dir() / f"{name}.json"
    net, batch, steps, *rest = RUNS[name]
    lr, seed = (rest[0] if rest else 1e-3), (rest[1] if len(rest) > 1 else 0)
    cfg = PolicyTrainConfig.for_profile("book", arm="white-mse", seed=seed, batch_size=batch, steps=steps, lr=lr,
                                        warmup_steps=100, **net)
    if path.exists():
        rec = json.loads(path.read_text())
        if rec.get("config") == json.loads(cfg.to_json()):
            return rec
    t0 = time.perf_counter()
    r = train_policy(cfg, out_dir() / name, show_progress=False, log=lambda s: None)
    train_s = time.perf_counter() - t0
    rec = dict(name=name, config=json.loads(cfg.to_json()), down_dims=list(cfg.down_dims), batch=batch, steps=steps,
               samples=batch * steps,
               train_s=train_s, samples_per_s=batch * steps / train_s, ema_val_mse=r.history["ema_val_mse"][-1],
               load_at_end=list(os.getloadavg()))
    for s, eta in SAMPLERS.items():
        e = evaluate(policy_factory(r.policy_path, "ddim", 10, eta),
                     PushTEvalConfig(n_episodes=50, max_steps=300, n_workers=1, batch_size=50), desc=f"eval {name}")
        rec[s] = dict(score=float(e["mean_score"]), success=float(e["success_rate"]))
    atomic_write_text(path, json.dumps(rec, indent=1))
    return rec


def table() -> str:
    rows = ["| run | down_dims | batch | lr | steps | samples | train s | samples/s | EMA val MSE | "
            "score, DDIM-10 eta 1 | success | score, DDIM-10 | success |", "|" + "---|" * 13]
    for name in RUNS:
        p = out_dir() / f"{name}.json"
        if not p.exists():
            continue
        r = json.loads(p.read_text())
        a, b = r["ddim10-eta1"], r["ddim10"]
        rows.append(f"| {name} | {'-'.join(map(str, r['down_dims']))} | {r['batch']} | {r['config']['lr']:g} | "
                    f"{r['steps']} | "
                    f"{r['samples']:,} | {r['train_s']:.0f} | "
                    f"{r['samples_per_s']:.0f} | {r['ema_val_mse']:.4f} | {a['score']:.3f} | {a['success']:.2f} | "
                    f"{b['score']:.3f} | {b['success']:.2f} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default=",".join(RUNS), help=f"comma list of {list(RUNS)}")
    p.add_argument("--jobs", type=int, default=2, help="runs at once, one core each (1 or 2)")
    p.add_argument("--table", action="store_true", help="print the table of finished runs and stop")
    a = p.parse_args(argv)
    if a.table:
        print(table())
        return 0
    names = [n for n in a.runs.split(",") if n]
    bad = [n for n in names if n not in RUNS]
    if bad:
        p.error(f"--runs: unknown run(s) {bad}; known {list(RUNS)}")
    if a.jobs not in (1, 2):
        p.error(f"--jobs must be 1 or 2, got {a.jobs}")
    os.environ.setdefault("BKEDIFF_PROGRESS", "0")
    if a.jobs == 1:
        for n in names:
            run_one(n)
    else:
        with mp.get_context("spawn").Pool(2) as pool:
            pool.map(run_one, names, chunksize=1)
    print(table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
