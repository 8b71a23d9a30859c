"""A learning-rate x budget sweep of the WIP forecasters on the same windows, and its recorded `full` run.

Every arm (the paper's CM forecaster, the CM forecaster predicting the white draw xi, colored noise + MSE, and
the LSTM) trains on the same training windows of `forecasters.make_splits` at each learning rate of the sweep
for ``short`` optimizer steps of ``cfg.batch_size`` windows; the learning rate with the lowest *validation* RMSE
of the point forecast (jobs, the same validation windows for every arm) is also tried with a wider network
(``SIZES``), the better size by validation RMSE is trained for ``long`` steps, and the best of all of an arm's runs
by validation RMSE is its configuration. Test metrics are computed for every
run but never used to choose. Each run is cached (and checkpointed: an interrupted sweep resumes).

``python -m bkediff_minimal.conwip.forecast_sweep --profile full --record`` writes ``results/conwip_forecasters``:
``summary.json`` (every run: arm, lr, steps x batch, wall time on one thread, curves, validation and test RMSE;
the chosen configuration per arm with its test metrics, events and DDPM check), the chosen weights and the
provenance. ``--profile ci`` runs the same code in seconds.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from ..experiments.artifacts import atomic_savez, atomic_write_text, cached, load_state_dict, save_state_dict
from ..experiments.recorded import write_provenance
from ..paths import results_root
from .configs import ForecastConfig
from .datasets import starvation_events
from .forecast_eval import event_metrics, rmse_metrics, sample_paths, x0_range
from .forecasters import ARMS, _tensors, make_infdiff, make_lstm, make_splits, train_infdiff, train_lstm

SWEEPS = {
    "ci": dict(lrs=(1e-3, 3e-3), short=20, long=40, sizes=("small", "large")),
    "full": dict(lrs=(1e-3, 3e-3), short=1_500, long=3_000, sizes=("small",)),
}
# network sizes: "small" is the book's (ForecastConfig's defaults), "large" doubles the widths
SIZES = {"small": {}, "large": dict(down_dims=(32, 64), step_embed_dim=64, lstm_hidden=128)}
METHODS = ("cm", "cm-xi", "mse", "lstm")
EXPERIMENT = "conwip_forecasters"


def _point_forecast(method: str, model, past_z, cfg, splits, clip, seed: int):
    """(point forecast in jobs, sample paths in jobs or None) for the windows of `past_z`."""
    if method == "lstm":
        with torch.no_grad():
            return splits.denormalize(model(past_z).numpy()), None
    paths = splits.denormalize(sample_paths(model, past_z, cfg, cfg.n_samples, seed=seed, clip=clip).numpy())
    return paths.mean(1), paths


def run_config(cfg: ForecastConfig, steps: int, size: str = "small") -> ForecastConfig:
    """The config of a sweep run: `cfg` with the run's budget and network size."""
    return dataclasses.replace(cfg, train_steps=steps, lstm_steps=steps, **SIZES[size],
                               val_every=max(1, min(cfg.val_every * max(1, steps // 1500), steps)))


def train_run(cfg: ForecastConfig, method: str, lr: float, steps: int, size: str = "small") -> dict:
    """One run of the sweep (cached): train `method` at (lr, steps, size), score it on validation and test windows."""
    run_cfg = run_config(cfg, steps, size)

    def compute(work: Path) -> dict:
        torch.set_num_threads(1)
        splits, _ = make_splits(run_cfg)
        t0 = time.perf_counter()
        if method == "lstm":
            model, info = train_lstm(dataclasses.replace(run_cfg, lstm_lr=lr), splits, work)
        else:
            loss, prediction = ARMS[method]
            model, info = train_infdiff(run_cfg, splits, work, loss=loss, prediction=prediction, lr=lr)
        train_s = time.perf_counter() - t0
        save_state_dict(model, work / "model.pt")
        clip = x0_range(splits, run_cfg.line_config().wip_cap) if run_cfg.clip_x0 else None
        out = {"method": method, "lr": lr, "steps": steps, "size": size, "batch": run_cfg.batch_size,
               "params": int(sum(p.numel() for p in model.parameters())), "train_s": train_s,
               "history": info["history"], "best_val_loss": info["best_val"]}
        for part in ("val", "test"):
            past_z, _ = _tensors(splits, part)
            pred, _ = _point_forecast(method, model, past_z, run_cfg, splits, clip, seed=cfg.seed + 1)
            out[f"{part}_rmse"] = float(np.sqrt(np.mean((pred - getattr(splits, part).future) ** 2)))
        return out

    return cached("conwip_forecast_sweep_run", {"cfg": json.loads(run_cfg.to_json()), "method": method, "lr": lr},
                  compute)


def load_run_model(cfg: ForecastConfig, run: dict, path: Path):
    """The network of a sweep run (`cfg` the sweep's base config) from a weight file."""
    rc = run_config(cfg, run["steps"], run.get("size", "small"))
    if run["method"] == "lstm":
        return load_state_dict(make_lstm(rc), path).eval()
    return load_state_dict(make_infdiff(rc, prediction=ARMS[run["method"]][1]), path).eval()


def ddpm_check(model, cfg: ForecastConfig, splits, n_windows: int = 32, n_samples: int = 4, clip=None) -> dict:
    """100-step DDPM paths of `model` on the first test windows: finite? the fraction outside [0, WIP cap]."""
    past_z, _ = _tensors(splits, "test")
    z = sample_paths(model, past_z[:n_windows], cfg, n_samples, seed=7, sampler="ddpm", clip=clip).numpy()
    jobs = splits.denormalize(z)
    cap = cfg.line_config().wip_cap
    return {"finite": bool(np.isfinite(jobs).all()), "min": float(np.nanmin(jobs)), "max": float(np.nanmax(jobs)),
            "outside": float(np.mean((jobs < -0.5) | (jobs > cap + 0.5)))}


def run_sweep(cfg: ForecastConfig, sweep: dict, progress_print=print) -> dict:
    """All runs of the sweep and the chosen configuration of each method (lowest validation RMSE)."""
    runs, chosen = [], {}
    for method in METHODS:
        short = [train_run(cfg, method, lr, sweep["short"]) for lr in sweep["lrs"]]
        best_lr = min(short, key=lambda r: r["val_rmse"])["lr"]
        sized = short + [train_run(cfg, method, best_lr, sweep["short"], size) for size in sweep["sizes"][1:]]
        best_size = min(sized, key=lambda r: r["val_rmse"])["size"]
        mine = sized + [train_run(cfg, method, best_lr, sweep["long"], best_size)]
        for r in mine:
            progress_print(
                f"{method:6s} lr {r['lr']:.0e} {r['size']:5s} steps {r['steps']:5d}: val RMSE {r['val_rmse']:.3f}, "
                f"test {r['test_rmse']:.3f}, {r['train_s']:.0f} s")
        runs += mine
        chosen[method] = min(mine, key=lambda r: r["val_rmse"])
    return {"runs": runs, "chosen": chosen}


def evaluate_chosen(cfg: ForecastConfig, chosen: dict) -> dict:
    """Test metrics, events and the DDPM check of each chosen run, with persistence and the training mean."""
    splits, _ = make_splits(cfg)
    line = cfg.line_config()
    clip = x0_range(splits, line.wip_cap) if cfg.clip_x0 else None
    past_z, _ = _tensors(splits, "test")
    truth = splits.test.future
    last = np.repeat(splits.test.past[:, -1:], cfg.horizon, axis=1)
    preds = {"persistence": last, "train_mean": np.broadcast_to(splits.mean, truth.shape)}
    true_ev, lit_true = starvation_events(truth, cfg.starvation_run), starvation_events(truth, 1)
    events, events_lit, ddpm, coverage = {}, {}, {}, {}
    for method, run in chosen.items():
        model = load_run_model(cfg, run, Path(run["_dir"]) / "model.pt")
        pred, paths = _point_forecast(method, model, past_z, cfg, splits, clip, seed=cfg.seed + 1)
        preds[method] = pred
        if paths is None:
            events[method] = event_metrics(starvation_events(pred, cfg.starvation_run), true_ev)
            events_lit[method] = event_metrics(starvation_events(pred, 1), lit_true)
        else:
            events[method] = event_metrics(starvation_events(paths, cfg.starvation_run).mean(1) >= 0.5, true_ev)
            events_lit[method] = event_metrics(starvation_events(paths, 1).mean(1) >= 0.5, lit_true)
            lo, hi = np.percentile(paths, 10, axis=1), np.percentile(paths, 90, axis=1)
            coverage[method] = float(np.mean((truth >= lo) & (truth <= hi)))
            ddpm[method] = {"clipped": ddpm_check(model, cfg, splits, clip=clip),
                            "unclipped": ddpm_check(model, cfg, splits, clip=None)}
    events_lit["always"] = event_metrics(np.ones_like(lit_true), lit_true)
    return {"metrics": {k: rmse_metrics(p, truth, splits, line.wip_cap) for k, p in preds.items()},
            "events": events, "events_literal": events_lit, "ddpm": ddpm, "coverage_10_90": coverage,
            "_arrays": {**{f"test_{k}": np.asarray(v, np.float32) for k, v in preds.items() if k in METHODS},
                        "test_truth": np.asarray(truth, np.float32)}}


def record(cfg: ForecastConfig, sweep: dict, out: Path) -> Path:
    """Run the sweep and write the record (summary, chosen weights, provenance) to `out`."""
    t0 = time.perf_counter()
    res = run_sweep(cfg, sweep)
    ev = evaluate_chosen(cfg, res["chosen"])
    (out / "weights").mkdir(parents=True, exist_ok=True)
    for method, run in res["chosen"].items():
        model = load_run_model(cfg, run, Path(run["_dir"]) / "model.pt")
        save_state_dict(model, out / "weights" / f"{method}.pt")
    strip = lambda r: {k: v for k, v in r.items() if not k.startswith("_")}  # noqa: E731
    summary = {"sweep": sweep, "runs": [strip(r) for r in res["runs"]],
               "chosen": {m: strip(r) for m, r in res["chosen"].items()}, **strip(ev)}
    atomic_savez(out / "predictions.npz", **ev["_arrays"])
    atomic_write_text(out / "summary.json", json.dumps(summary, default=float))
    write_provenance(EXPERIMENT, {"forecast": json.loads(cfg.to_json()), "sweep": sweep},
                     [run_sweep, evaluate_chosen, record], time.perf_counter() - t0)
    return out


def read_record(root: Path | None = None) -> dict | None:
    """The recorded summary (None if there is none)."""
    folder = (results_root() if root is None else Path(root)) / EXPERIMENT
    if not (folder / "summary.json").exists():
        return None
    out = json.loads((folder / "summary.json").read_text())
    with np.load(folder / "predictions.npz", allow_pickle=False) as z:
        out["arrays"] = {k: z[k] for k in z.files}
    out["dir"] = str(folder)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", choices=sorted(SWEEPS), default="full")
    ap.add_argument("--record", action="store_true", help=f"write results/{EXPERIMENT}")
    args = ap.parse_args(argv)
    cfg = ForecastConfig.for_profile("ci" if args.profile == "ci" else "book")
    sweep = SWEEPS[args.profile]
    if args.record:
        print(record(cfg, sweep, results_root() / EXPERIMENT))
    else:
        res = run_sweep(cfg, sweep)
        print({m: (r["lr"], r["steps"], round(r["val_rmse"], 3)) for m, r in res["chosen"].items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
