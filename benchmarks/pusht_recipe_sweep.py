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
    .venv/bin/python benchmarks/pusht_recipe_sweep.py --check      # which runs a sweep would (re)train
    .venv/bin/python benchmarks/pusht_recipe_sweep.py --record     # results/pusht_recipe_sweep/ from the JSONs

Every run states its training fields (arm, lr, steps, warm-up, down_dims, step-embedding dim, batch) explicitly:
the book profile's defaults changed after the runs (lr 1e-3, 1,600 steps) and must not leak into them.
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
BATCH = 256
WARMUP = 100
SMALL = dict(down_dims=(16, 32, 64), diffusion_step_embed_dim=16)
BOOK = dict(down_dims=(32, 64, 128), diffusion_step_embed_dim=32)


def _run(arm: str, net: dict, lr: float, steps: int = STEPS, batch: int = BATCH) -> dict:
    """A run's `PolicyTrainConfig` overrides, every field the sweep set or relied on stated explicitly.

    The book profile's defaults have changed since the runs were made (lr 1e-4 -> 1e-3, steps 800 -> 1600), so
    nothing here may come from them: with the fields spelled out, a finished run's JSON keeps matching the config
    built now (``--check``) and is not retrained.
    """
    return dict(arm=arm, **net, lr=lr, steps=steps, warmup_steps=WARMUP, batch_size=batch)


RUNS = {  # name: PolicyTrainConfig overrides of the book profile
    # the conditioning question (part 1): same net, lr, steps, seed; only the arm differs
    "white-mse": _run("white-mse", BOOK, 1e-4),
    "colored-mse": _run("colored-mse", BOOK, 1e-4),
    "colored-cm": _run("colored-cm", BOOK, 1e-4),
    "colored-cm-xi": _run("colored-cm-xi", BOOK, 1e-4),
    # width x learning rate for the standard DDPM arm (white-mse above is w32-lr1e-4)
    "w32-lr1e-3": _run("white-mse", BOOK, 1e-3),
    "w16-lr1e-4": _run("white-mse", SMALL, 1e-4),
    "w16-lr1e-3": _run("white-mse", SMALL, 1e-3),
    "colored-cm-lr1e-3": _run("colored-cm", BOOK, 1e-3),
    "colored-cm-xi-lr1e-3": _run("colored-cm-xi", BOOK, 1e-3),
    # score against compute: 3x the samples
    "long-w32-lr1e-3": _run("white-mse", BOOK, 1e-3, steps=3 * STEPS),
    "long-colored-cm-xi-lr1e-3": _run("colored-cm-xi", BOOK, 1e-3, steps=3 * STEPS),
    "long6-w32-lr1e-3": _run("white-mse", BOOK, 1e-3, steps=6 * STEPS),  # 1.2M samples
    # optimizer steps against samples: long6's 4,800 steps at a quarter / an eighth of the batch
    "b64-w32-lr1e-3": _run("white-mse", BOOK, 1e-3, steps=6 * STEPS, batch=64),  # 307k samples
    "b32-w32-lr1e-3": _run("white-mse", BOOK, 1e-3, steps=6 * STEPS, batch=32),  # 154k samples
}
GROUPS = {
    "cond": ["white-mse", "colored-mse", "colored-cm", "colored-cm-xi"],
    "sweep": ["w32-lr1e-3", "w16-lr1e-4", "w16-lr1e-3", "colored-cm-lr1e-3", "colored-cm-xi-lr1e-3"],
    "long": ["long-w32-lr1e-3", "long-colored-cm-xi-lr1e-3", "long6-w32-lr1e-3"],
    "batch": ["b64-w32-lr1e-3", "b32-w32-lr1e-3"],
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


def run_tag(name: str, seed: int = 0) -> str:
    return name if seed == 0 else f"{name}-s{seed}"


def run_config(name: str, seed: int = 0):
    """The `PolicyTrainConfig` of run `name` (book profile + the run's explicit fields)."""
    from bkediff_minimal.pusht.train import PolicyTrainConfig

    return PolicyTrainConfig.for_profile("book", seed=seed, **RUNS[name])


def _recorded_runs(out: Path) -> list[tuple[str, int, Path]]:
    """(run name, seed, JSON path) of every defined run with a JSON under `out` (seed 0 and any ``-s<seed>``)."""
    found = []
    for name in RUNS:
        for p in sorted(out.glob(f"{name}*.json")):
            rest = p.stem[len(name):]
            if rest == "":
                found.append((name, 0, p))
            elif rest.startswith("-s") and rest[2:].isdigit():
                found.append((name, int(rest[2:]), p))
    return found


def check(out: Path) -> int:
    """For every defined run: does its JSON's config equal the config built now (i.e. would it be kept)?

    Prints one line per run (seed 0, plus any other seed with a JSON) and returns the number of runs that a
    sweep command would (re)train: no JSON, no finished training, or a config that differs (fields listed).
    """
    recorded = {(n, sd): p for n, sd, p in _recorded_runs(out)}
    todo = 0
    for name in RUNS:
        seeds = sorted({0} | {sd for n, sd in recorded if n == name})
        for seed in seeds:
            tag = run_tag(name, seed)
            cfg = json.loads(run_config(name, seed).to_json())
            p = recorded.get((name, seed))
            if p is None:
                todo += 1
                print(f"{tag:28s} NO JSON: would train")
                continue
            rec = json.loads(p.read_text())
            got = rec.get("config", {})
            diff = sorted(k for k in set(cfg) | set(got) if cfg.get(k) != got.get(k))
            evals = ", ".join(sorted(k for k in rec if k.startswith("eval_"))) or "no evaluation"
            if diff:
                todo += 1
                print(f"{tag:28s} MISMATCH: would retrain; " + "; ".join(
                    f"{k}: json {got.get(k)!r} vs now {cfg.get(k)!r}" for k in diff))
            elif "history" not in rec:
                todo += 1
                print(f"{tag:28s} config matches, training not finished: would train")
            else:
                print(f"{tag:28s} config matches: kept (not retrained); {evals}")
    print(f"{todo} of the defined runs would be (re)trained")
    return todo


def _mtime_utc(p: Path) -> str | None:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(p.stat().st_mtime)) if p.exists() else None


def record(out: Path) -> int:
    """Write ``results/pusht_recipe_sweep/runs.json`` (one row per finished run), its provenance and its canary.

    Reads the finished run JSONs only (no training, no evaluation). A run whose config no longer equals the
    config built now is left out (``--check`` says which). The fingerprint and canary are those of the code the
    runs used: each run's JSON names its code's fingerprint; they must all agree with today's code, else record
    from a checkout of the commit that ran them.
    """
    from bkediff_minimal.experiments.artifacts import atomic_write_text, source_hash
    from bkediff_minimal.experiments.canary import record as record_canary
    from bkediff_minimal.experiments.recorded import write_provenance
    from bkediff_minimal.paths import results_root

    rows, configs, runs_meta, missing, skipped = [], {}, {}, [], []
    wall = 0.0
    recorded = {(n, sd): p for n, sd, p in _recorded_runs(out)}
    for name in RUNS:
        if (name, 0) not in recorded:
            missing.append(name)
    for (name, seed), p in recorded.items():
        rec = json.loads(p.read_text())
        tag = run_tag(name, seed)
        cfg = json.loads(run_config(name, seed).to_json())
        if rec.get("config") != cfg or "history" not in rec:
            skipped.append(tag)
            continue
        c, h, m = rec["config"], rec["history"], rec["modes"]
        evs = {k: v for k, v in rec.items() if k.startswith("eval_")}
        best = max(evs.values(), key=lambda v: v["n_episodes"]) if evs else None  # the largest evaluation
        eval_wall = float(sum(v.get("wall_s", 0.0) for v in evs.values()))
        policy_file = Path(rec["policy"])
        trained_at = _mtime_utc(policy_file if policy_file.is_absolute() else Path.cwd() / policy_file)
        rows.append(dict(
            name=tag, run=name, seed=seed, arm=c["arm"], down_dims=c["down_dims"],
            diffusion_step_embed_dim=c["diffusion_step_embed_dim"], lr=c["lr"], batch=c["batch_size"],
            steps=rec["steps"], warmup_steps=c["warmup_steps"], params=rec["params"], samples=rec["samples"],
            mflop_per_sample=rec["flops_per_sample"] / 1e6, train_tflop=rec["train_flops"] / 1e12,
            wall_s=rec["train_wall_s"], samples_per_s=rec["samples_per_s"], val_mse=h["val_mse"][-1],
            ema_val_mse=h["ema_val_mse"][-1], rel_err_top3=m["rel_top3"], rel_err_rest=m["rel_rest"],
            score=best["mean_score"] if best else None, success=best["success_rate"] if best else None,
            n_episodes=best["n_episodes"] if best else 0,
            evaluations={k: dict(mean_score=v["mean_score"], success_rate=v["success_rate"],
                                 n_episodes=v["n_episodes"], wall_s=v.get("wall_s")) for k, v in sorted(evs.items())},
            random_policy_score=None,  # this script does not evaluate a random-policy baseline
            trained_at=trained_at, recorded_at=_mtime_utc(p), torch_threads=rec.get("torch_threads"),
            load_at_end=rec.get("load_at_end")))
        configs[tag] = cfg
        runs_meta[tag] = dict(trained_at=trained_at, json_written_at=_mtime_utc(p), train_wall_s=rec["train_wall_s"],
                              eval_wall_s=eval_wall, load_at_end=rec.get("load_at_end"),
                              torch_threads=rec.get("torch_threads"))
        wall += float(rec["train_wall_s"]) + eval_wall
    folder = results_root() / "pusht_recipe_sweep"
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "runs.json", json.dumps(rows, indent=1))
    config = dict(profile="book", runs=configs,
                  evaluation=dict(sampler="ddim", keys="eval_ddim<steps>_<episodes>", max_steps=300,
                                  seeds="100000 + i (pusht.evaluate.EVAL_SEED_START)", weights="EMA", n_workers=1))
    torch.set_num_threads(1)  # the provenance's machine entry: the runs used 1 torch thread each
    try:
        artifacts = str(out.resolve().relative_to(Path(__file__).resolve().parents[1]))
    except ValueError:
        artifacts = str(out)
    used = {json.loads(p.read_text()).get("source_hash") for p in recorded.values()}
    now = source_hash(Path(__file__))
    if used != {now}:
        raise SystemExit(f"error: the runs used code {sorted(map(str, used))}, today's is {now}: record from a "
                         "checkout of the commit that ran them")
    prov = write_provenance(
        "pusht_recipe_sweep", config, [Path(__file__)], wall,
        note=("wall_s is the sum of the runs' training and evaluation times (two ran in parallel), not elapsed "
              "time."),
        script="benchmarks/pusht_recipe_sweep.py", artifacts=artifacts, runs=runs_meta,
        missing_runs=missing, skipped_runs_config_mismatch=skipped,
        random_policy_baseline="not measured by this script")
    record_canary("pusht_recipe_sweep")
    print(f"wrote {folder / 'runs.json'} ({len(rows)} runs) and {prov}"
          + (f"; missing: {missing}" if missing else "")
          + (f"; skipped (config mismatch): {skipped}" if skipped else ""))
    return 0


def run_one(name: str, out: Path, episodes: int, inference_steps: int, seed: int = 0) -> dict:
    from bkediff_minimal.experiments.artifacts import atomic_write_text, source_hash
    from bkediff_minimal.pusht.evaluate import PushTEvalConfig, evaluate
    from bkediff_minimal.pusht.policy import DiffusionPolicy, policy_factory
    from bkediff_minimal.pusht.train import load_demonstrations, per_mode_error, train_policy

    tag = run_tag(name, seed)  # one JSON and one run folder per (run, seed)
    path = out / f"{tag}.json"
    rec = json.loads(path.read_text()) if path.exists() else {}
    cfg = run_config(name, seed)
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
                   load_at_end=list(np.round(__import__("os").getloadavg(), 2)),
                   source_hash=source_hash(Path(__file__)))  # the fingerprint of the code this run used
        atomic_write_text(path, json.dumps(rec, indent=1))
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
        atomic_write_text(path, json.dumps(rec, indent=1))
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
    ap.add_argument("--check", action="store_true", help="only say, for every defined run, whether its JSON's "
                    "config equals the config built now (kept) or it would be (re)trained; trains nothing")
    ap.add_argument("--record", action="store_true", help="only write results/pusht_recipe_sweep/runs.json and "
                    "provenance.json from the finished run JSONs; trains nothing")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.table:
        print(table(out))
        return 0
    if a.check:
        return 1 if check(out) else 0
    if a.record:
        return record(out)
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
