"""Evaluation of the two WIP forecasters on the same test windows: RMSE (in jobs, over the WIP cap, over the
targets' standard deviation, in z units), starvation-event recall and precision, and the coverage of the
InfDiff sample fan. A starvation event (chapter "WIP forecasting") is a station's queue empty at
``cfg.starvation_run`` or more consecutive snapshots of the 16-step horizon; the literal "hits 0" event is also
reported. The point forecast of InfDiff is the mean of its sample paths; its event forecast is "at least half
the sample paths have the event".
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from ..diffusion import NoiseSchedule, ddim_sample, ddpm_sample
from ..experiments.artifacts import cached
from .configs import ForecastConfig
from .datasets import WindowSplits, starvation_events
from .forecasters import _tensors, forecast_noise, load_forecasters, make_splits, train_forecasters


class ClippedX0(torch.nn.Module):
    """A noise predictor whose x0 estimate is clipped to a per-station box [lo_k, hi_k] (z units).

    It returns eps' = (x_t - sqrt(abar_t) clip(x0_hat)) / sqrt(1 - abar_t), the noise consistent with the clipped
    x0_hat, so the DDPM posterior and the DDIM update both see the clipped estimate. Without it, at the last
    training step (abar ~ 2e-7) x0_hat = (x_t - sqrt(1 - abar) eps_hat) / sqrt(abar) multiplies the network's error
    by ~2000, and the first DDPM step carries that error into the chain (the diagnosis in chapter 21)."""

    def __init__(self, model, schedule: NoiseSchedule, lo: torch.Tensor, hi: torch.Tensor):
        super().__init__()
        self.model, self.schedule = model, schedule
        self.lo, self.hi = lo.reshape(1, 1, -1), hi.reshape(1, 1, -1)

    def forward(self, x, t, cond=None):
        eps = self.model(x, t, cond)
        ab = self.schedule.alphas_cumprod.to(x.device, x.dtype)[t].view(-1, 1, 1)
        x0 = (x - (1 - ab).sqrt() * eps) / ab.sqrt()
        x0 = torch.maximum(torch.minimum(x0, self.hi.to(x)), self.lo.to(x))
        return (x - ab.sqrt() * x0) / (1 - ab).sqrt()


def x0_range(splits: WindowSplits, wip_cap: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The physical range of a queue, [0, WIP cap] jobs, in each station's z units."""
    lo, hi = splits.normalize(np.zeros((1, 1, len(splits.mean)))), splits.normalize(np.full((1, 1, len(splits.mean)),
                                                                                             float(wip_cap)))
    return torch.tensor(lo.ravel(), dtype=torch.float32), torch.tensor(hi.ravel(), dtype=torch.float32)


@torch.no_grad()
def sample_paths(model, past_z: torch.Tensor, cfg: ForecastConfig, n_samples: int, seed: int = 0,
                 sampler: str = "ddim", batch: int = 4096, clip: tuple | None = None) -> torch.Tensor:
    """Sample paths (B, n_samples, H, d) in z-space; colored reverse noise (substitution III).

    ``sampler='ddim'``: DDIM with eta = 1 (stochastic, the DDPM variance) on ``cfg.ddim_steps`` steps;
    ``'ddpm'``: all ``cfg.diffusion_steps`` ancestral steps. ``clip=(lo, hi)`` (per-station z bounds, e.g.
    `x0_range`) clips the x0 estimate at every step (`ClippedX0`).
    """
    noise, schedule = forecast_noise(cfg), NoiseSchedule(cfg.diffusion_steps)
    if clip is not None:
        model = ClippedX0(model, schedule, *clip)
    B, d = past_z.shape[0], past_z.shape[-1]
    cond = past_z.flatten(1).repeat_interleave(n_samples, 0)
    gen = torch.Generator().manual_seed(seed)
    out = []
    for i in range(0, len(cond), batch):
        c = cond[i:i + batch]
        shape = (len(c), cfg.horizon, d)
        if sampler == "ddim":
            x = ddim_sample(model, shape, noise, schedule, cond=c, num_inference_steps=cfg.ddim_steps, eta=1.0,
                            generator=gen)
        elif sampler == "ddpm":
            x = ddpm_sample(model, shape, noise, schedule, cond=c, generator=gen)
        else:
            raise ValueError(f"sampler={sampler!r}; expected 'ddim' or 'ddpm'")
        out.append(x)
    return torch.cat(out).view(B, n_samples, cfg.horizon, d)


def rmse_metrics(pred_jobs: np.ndarray, truth_jobs: np.ndarray, splits: WindowSplits, wip_cap: int) -> dict:
    """RMSE in jobs (overall and per station), normalized by the WIP cap and by the test targets' std."""
    err = pred_jobs - truth_jobs
    rmse = float(np.sqrt(np.mean(err**2)))
    per_station = np.sqrt(np.mean(err**2, axis=(0, 1)))
    per_step = np.sqrt(np.mean(err**2, axis=(0, 2)))
    z_rmse = float(np.sqrt(np.mean((err / splits.std) ** 2)))
    return {"rmse": rmse, "rmse_over_cap": rmse / wip_cap, "rmse_over_std": rmse / float(truth_jobs.std()),
            "rmse_z": z_rmse, "rmse_per_station": per_station.tolist(), "rmse_per_step": per_step.tolist()}


def event_metrics(pred_events: np.ndarray, true_events: np.ndarray) -> dict:
    """Recall, precision and F1 of predicted events against the events of the true future (all stations)."""
    p, t = np.asarray(pred_events, bool), np.asarray(true_events, bool)
    tp, fp, fn = np.sum(p & t), np.sum(p & ~t), np.sum(~p & t)
    recall = tp / max(tp + fn, 1)
    precision = tp / max(tp + fp, 1)
    f1 = 2 * precision * recall / max(precision + recall, 1e-12)
    return {"recall": float(recall), "precision": float(precision), "f1": float(f1), "base_rate": float(t.mean()),
            "n_events": int(t.sum())}


def run_forecasting(cfg: ForecastConfig, refresh: bool = False) -> dict:
    """Train both forecasters (cached) and evaluate them on the same test windows."""

    trained = train_forecasters(cfg)

    def compute(work: Path) -> dict:
        splits, _ = make_splits(cfg)
        line = cfg.line_config()
        diff, lstm = load_forecasters(cfg, trained)
        diff_mse, _ = load_forecasters(cfg, trained, arm="mse")
        diff_xi, _ = load_forecasters(cfg, trained, arm="cm-xi")
        clip = x0_range(splits, line.wip_cap) if cfg.clip_x0 else None

        tp, _ = _tensors(splits, "test")
        truth = splits.test.future
        with torch.no_grad():
            lstm_pred = splits.denormalize(lstm(tp).numpy())
        t0 = time.perf_counter()
        paths = splits.denormalize(sample_paths(diff, tp, cfg, cfg.n_samples, seed=cfg.seed + 1, clip=clip).numpy())
        sample_s = time.perf_counter() - t0
        diff_pred = paths.mean(1)
        paths_mse = splits.denormalize(sample_paths(diff_mse, tp, cfg, cfg.n_samples, seed=cfg.seed + 1,
                                                    clip=clip).numpy())
        mse_pred = paths_mse.mean(1)
        paths_xi = splits.denormalize(sample_paths(diff_xi, tp, cfg, cfg.n_samples, seed=cfg.seed + 1,
                                                   clip=clip).numpy())
        xi_pred = paths_xi.mean(1)
        last = np.repeat(splits.test.past[:, -1:], cfg.horizon, axis=1)  # persistence: the last snapshot
        train_mean = np.broadcast_to(splits.mean, truth.shape)

        true_ev = starvation_events(truth, cfg.starvation_run)
        p_event = starvation_events(paths, cfg.starvation_run).mean(1)  # fraction of sample paths with an event
        ev = {
            "infdiff_paths": event_metrics(p_event >= 0.5, true_ev),
            "infdiff_mean": event_metrics(starvation_events(diff_pred, cfg.starvation_run), true_ev),
            "colored_mse_paths": event_metrics(starvation_events(paths_mse, cfg.starvation_run).mean(1) >= 0.5,
                                               true_ev),
            "cm_xi_paths": event_metrics(starvation_events(paths_xi, cfg.starvation_run).mean(1) >= 0.5, true_ev),
            "lstm": event_metrics(starvation_events(lstm_pred, cfg.starvation_run), true_ev),
            "persistence": event_metrics(starvation_events(last, cfg.starvation_run), true_ev),
        }
        lit_true = starvation_events(truth, 1)  # the literal event: the queue hits 0 within the horizon
        ev_lit = {
            "infdiff_paths": event_metrics(starvation_events(paths, 1).mean(1) >= 0.5, lit_true),
            "cm_xi_paths": event_metrics(starvation_events(paths_xi, 1).mean(1) >= 0.5, lit_true),
            "lstm": event_metrics(starvation_events(lstm_pred, 1), lit_true),
            "always": event_metrics(np.ones_like(lit_true), lit_true),
        }
        def coverage(p):
            return float(np.mean((truth >= np.percentile(p, 10, axis=1)) & (truth <= np.percentile(p, 90, axis=1))))

        n_fan = min(8, len(truth))
        return {
            "metrics": {name: rmse_metrics(p, truth, splits, line.wip_cap)
                        for name, p in (("infdiff", diff_pred), ("cm_xi", xi_pred), ("colored_mse", mse_pred),
                                        ("lstm", lstm_pred),
                                        ("persistence", last), ("train_mean", train_mean))},
            "events": ev, "events_literal": ev_lit,
            "coverage_10_90": {"infdiff": coverage(paths), "cm_xi": coverage(paths_xi),
                               "colored_mse": coverage(paths_mse)},
            "path_std": {"infdiff": paths.std(1).mean(0).mean(0).tolist(),
                         "cm_xi": paths_xi.std(1).mean(0).mean(0).tolist(),
                         "colored_mse": paths_mse.std(1).mean(0).mean(0).tolist(),
                         "truth_conditional_proxy": np.abs(truth - lstm_pred).mean((0, 1)).tolist()},
            "infdiff_info": trained["infdiff_info"], "infdiff_mse_info": trained["infdiff_mse_info"],
            "infdiff_xi_info": trained["infdiff_xi_info"],
            "lstm_info": trained["lstm_info"],
            "train_s": {**trained["train_s"], "sampling": sample_s},
            "n_windows": {k: len(getattr(splits, k)) for k in ("train", "val", "test")},
            "bounds": {k: list(map(int, v)) for k, v in splits.bounds.items()},
            "mean": splits.mean, "std": splits.std,
            "fan_past": splits.test.past[:n_fan], "fan_truth": truth[:n_fan], "fan_paths": paths[:n_fan],
            "fan_lstm": lstm_pred[:n_fan], "fan_paths_mse": paths_mse[:n_fan], "fan_paths_xi": paths_xi[:n_fan],
            "test_lstm": lstm_pred, "test_infdiff": diff_pred, "test_colored_mse": mse_pred, "test_cm_xi": xi_pred,
            "test_truth": truth,
        }

    return cached("conwip_forecast_eval", cfg, compute, refresh=refresh)
