"""The residual bottleneck detector (the paper's "Experiment 2: KG Residual Bottleneck Detector") and the simple
detectors a plant engineer would try first.

The paper defines, "computed per-station k using only that station's local queue trajectory",

    R^k(u_hat) := || d_s u_hat^k + < -x/2, grad_x u_hat^k >_H + 1/2 Tr[C Hess u_hat^k] ||_H,

with u_hat never defined precisely. We use the reverse-time residual of the trained denoiser
(`bkediff_minimal.residual.reverse_residual`, docs/DESIGN.md, "The Kolmogorov residual"): with h_theta(x, s) the
denoiser's posterior mean of the clean future given a noised one,

    R_rev[theta](x, s) = d_s h_theta - < x/2 - eta_theta / sqrt(1 - e^{-s}), grad h_theta > - 1/2 Tr(C Hess h_theta),

which is zero for the exact denoiser. It is a field over (horizon step, station); the *residual of station k* is
its H-norm over the horizon restricted to channel k,

    r_k(x, s) = ( sum_i w_i R_rev[theta](x, s)_{i k}^2 )^{1/2}      (trapezoid weights w on t_i = i/15).

Evaluated where the denoiser is used: at x = X_s, the station queues' observed future (z-scored) noised to OU
time s, X_s = e^{-s/2} x_0 + sqrt(1 - e^{-s}) eta, eta ~ N(0, C), conditioned on the observed past. A run's score
of station k is the mean of r_k over its windows and the chosen s values. The network sees all six stations (it
is conditioned on the whole past), but r_k only reads the component of the residual that belongs to station k's
own trajectory. The trace is exact (96 directions) or a colored Hutchinson estimate.

Baselines (one score per station and run; the largest score names the bottleneck):

* ``mean_queue``: the station's mean queue over the run (Little: the bottleneck holds the jobs);
* ``busy_fraction``: the fraction of snapshots with a non-empty queue (a snapshot estimate of utilization);
* ``lstm_error``: the LSTM forecaster's RMSE on that station's future (z units), the "LSTM+CONWIP" detector;
* ``denoiser_error``: the denoiser's per-station Cameron-Martin error ||L^{-1}(eta_theta - eta)_k||^2 / t_p,
  the usual diffusion anomaly score;
* ``random``: a uniformly random ranking (expected Precision@1 = 1/6, the paper's 0.167).

Ground truth: the bottleneck named by the throughput LP's shadow prices (`conwip.lp.throughput_lp`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from ..diffusion import NoiseSchedule, q_sample
from ..experiments.artifacts import cached
from ..experiments.config import ExperimentConfig
from ..experiments.progress import progress
from ..residual import continuous_eps, h_norm, reverse_residual
from .configs import ForecastConfig
from .datasets import make_windows
from .forecasters import forecast_noise, load_forecasters, make_splits, train_forecasters
from .line import LineConfig, simulate_line
from .lp import throughput_lp

#: The detectors compared, the residual first (each names the station it scores highest as the bottleneck).
DETECTORS = ("residual", "denoiser_error", "lstm_error", "mean_queue", "busy_fraction", "random")


@dataclass(frozen=True)
class DetectorConfig(ExperimentConfig):
    """The bottleneck detector: independent short runs, the trained forecaster, every bottleneck position."""

    n_runs: int = 100
    run_steps: int = 400  # snapshots per run (after the warm-up)
    warmup_steps: int = 200
    windows_per_run: int = 16  # windows of each run the residual is averaged over
    position_runs: int = 20  # runs per bottleneck position
    residual_s: tuple = (0.1, 0.5)  # OU times s at which the residual is evaluated
    hutchinson_probes: int = 8  # colored Hutchinson probes for Tr(C Hess); 0: the exact trace (96 directions)
    flag_ratio: float = 2.0  # F1: a station is flagged when its score >= flag_ratio x the mean of the others
    seed: int = 1000
    SIZES: ClassVar[dict] = {
        "ci": dict(n_runs=4, run_steps=120, warmup_steps=50, windows_per_run=4, position_runs=2, residual_s=(0.3,),
                   hutchinson_probes=2),
        "book": {},
        "paper": dict(run_steps=2_000, windows_per_run=128, position_runs=100, hutchinson_probes=0),
    }


# ------------------------------------------------------------------------------------------- scores
def station_residual(eps_s, x_s: torch.Tensor, s: torch.Tensor, noise, probes: int = 8,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """r_k(x, s) = ||R_rev[theta](x, s)_{., k}||_H for every station k: (B, n_stations).

    `eps_s(x, s)` is the denoiser in continuous OU time (`residual.continuous_eps` for a step-indexed network);
    ``probes=0`` takes the exact trace, otherwise a colored Hutchinson estimate with that many probes.
    """
    kind, n = ("exact", 8) if probes == 0 else ("gaussian", int(probes))
    R = reverse_residual(eps_s, x_s, s, noise, probes=kind, n_probes=n, generator=generator).detach()
    return torch.stack([h_norm(R[..., k:k + 1]) for k in range(R.shape[-1])], dim=-1)


def station_residuals(model, past_z: torch.Tensor, future_z: torch.Tensor, fcfg: ForecastConfig,
                      s_values, probes: int = 8, seed: int = 0) -> np.ndarray:
    """r_k per window and station, (W, n_stations), at the noised observed future, averaged over `s_values`."""
    noise, schedule = forecast_noise(fcfg), NoiseSchedule(fcfg.diffusion_steps)
    gen = torch.Generator().manual_seed(seed)
    W = len(past_z)
    out = torch.zeros(W, future_z.shape[-1])
    eps_s = continuous_eps(model, schedule, past_z.flatten(1))
    for s in s_values:
        eta = noise.sample(future_z.shape, generator=gen)
        x_s = np.exp(-s / 2) * future_z + np.sqrt(1 - np.exp(-s)) * eta  # the forward marginal at OU time s
        out += station_residual(eps_s, x_s, torch.full((W,), float(s)), noise, probes, gen)
    return (out / len(s_values)).numpy()


@torch.no_grad()
def denoiser_errors(model, past_z, future_z, fcfg: ForecastConfig, seed: int = 0, n_t: int = 4) -> np.ndarray:
    """Per-station Cameron-Martin denoising error ||L^{-1}(eta_theta - eta)_k||^2 / t_p, (W, n_stations)."""
    noise, schedule = forecast_noise(fcfg), NoiseSchedule(fcfg.diffusion_steps)
    gen = torch.Generator().manual_seed(seed)
    acc = torch.zeros(len(past_z), future_z.shape[-1])
    for _ in range(n_t):
        t = torch.randint(0, schedule.num_train_timesteps, (len(past_z),), generator=gen)
        x_t, eta = q_sample(future_z, t, noise, schedule, generator=gen)
        w = noise.whiten(model(x_t, t, past_z.flatten(1)) - eta)
        acc += (w**2).mean(-2)
    return (acc / n_t).numpy()


def _normalize(q: np.ndarray, mean, std, normalization: str):
    if normalization == "train":
        return (q - mean) / std
    if normalization == "run":  # the run's own statistics: scale-free, nothing from the training line
        return (q - q.mean(0)) / np.where(q.std(0) > 0, q.std(0), 1.0)
    raise ValueError(f"normalization={normalization!r}; expected 'train' or 'run'")


def run_windows(queues: np.ndarray, fcfg: ForecastConfig, n_windows: int):
    """`n_windows` evenly spaced (past, future) windows of one run's snapshots (T, n_stations)."""
    w = make_windows(np.asarray(queues, float), fcfg.past, fcfg.horizon)
    pick = np.unique(np.linspace(0, len(w) - 1, n_windows).round().astype(int))
    return w.past[pick], w.future[pick]


def score_runs(runs: list, diff, lstm, mean, std, fcfg: ForecastConfig, dcfg: DetectorConfig,
               normalization: str = "train", seed: int = 0, chunk: int = 256) -> dict:
    """Every detector's score per station for each run's queue snapshots; returns detector -> (R, n_stations).

    The windows of all runs are stacked and the residual is computed in chunks of `chunk` windows (one autodiff
    call per chunk: on a CPU the per-call overhead, not the arithmetic, dominates small batches).
    """
    pasts, futs = [], []
    for q in runs:
        p, f = run_windows(q, fcfg, dcfg.windows_per_run)
        pasts.append(_normalize(p, mean, std, normalization)), futs.append(_normalize(f, mean, std, normalization))
    nw = [len(p) for p in pasts]
    if len(set(nw)) != 1:
        raise ValueError("runs must have the same length (same number of windows)")
    R, W = len(runs), nw[0]
    past = torch.tensor(np.concatenate(pasts), dtype=torch.float32)
    fut = torch.tensor(np.concatenate(futs), dtype=torch.float32)
    t0 = time.perf_counter()
    res = np.concatenate([station_residuals(diff, past[i:i + chunk], fut[i:i + chunk], fcfg, dcfg.residual_s,
                                            dcfg.hutchinson_probes, seed + i) for i in range(0, len(past), chunk)])
    res_s = time.perf_counter() - t0
    with torch.no_grad():
        lstm_err = np.sqrt(((lstm(past) - fut) ** 2).mean(1).numpy())
    den = denoiser_errors(diff, past, fut, fcfg, seed)
    per_run = lambda a: a.reshape(R, W, -1).mean(1)
    qs = [np.asarray(q, float) for q in runs]
    rng = np.random.default_rng(seed)
    return {
        "residual": per_run(res), "denoiser_error": per_run(den), "lstm_error": per_run(lstm_err),
        "mean_queue": np.array([q.mean(0) for q in qs]), "busy_fraction": np.array([(q > 0).mean(0) for q in qs]),
        "random": rng.random((R, qs[0].shape[1])), "residual_s_per_run": res_s / R,
    }


def detection_metrics(scores: np.ndarray, truth: np.ndarray, flag_ratio: float = 2.0) -> dict:
    """Precision@1, F1 of the flag rule, and the SNR (mean score at the bottleneck / mean at the others).

    `scores` is (R, n_stations), `truth` (R,) the LP bottleneck of each run. A station is flagged when its score is
    at least `flag_ratio` times the mean score of the other stations; F1 counts flags over all (run, station)
    pairs, so a detector that flags several stations or none is penalized (top-1 alone would make F1 = P@1).
    """
    S, y = np.asarray(scores, float), np.asarray(truth, int)
    R, n = S.shape
    onehot = np.zeros_like(S, dtype=bool)
    onehot[np.arange(R), y] = True
    p_at_1 = float(np.mean(np.argmax(S, 1) == y))
    others_mean = (S.sum(1, keepdims=True) - S) / (n - 1)
    flags = S >= flag_ratio * others_mean
    tp, fp, fn = np.sum(flags & onehot), np.sum(flags & ~onehot), np.sum(~flags & onehot)
    prec, rec = tp / max(tp + fp, 1), tp / max(tp + fn, 1)
    f1 = 2 * prec * rec / max(prec + rec, 1e-12)
    at_b, at_o = S[onehot], S[~onehot]
    return {"p_at_1": p_at_1, "f1": float(f1), "precision": float(prec), "recall": float(rec),
            "mean_bottleneck": float(at_b.mean()), "mean_others": float(at_o.mean()),
            "snr": float(at_b.mean() / at_o.mean()) if at_o.mean() != 0 else float("inf"),
            "separation": float((at_b.mean() - at_o.mean()) / (at_o.std() + 1e-12))}


def _study(dcfg: DetectorConfig, fcfg: ForecastConfig, diff, lstm, mean, std, positions, n_runs, normalizations,
           seed0, desc) -> dict:
    """Every detector on `n_runs` simulated runs per bottleneck position, under each of `normalizations`
    ('train' / 'run'): {normalization: {'scores', 'truth', 'position', 'latency_s'}}. The runs of a position are
    simulated once and scored under every normalization (the same runs, so the two are compared run by run)."""
    out = {nm: {d: [] for d in DETECTORS} for nm in normalizations}
    lat = {nm: [] for nm in normalizations}
    truth, pos = [], []
    for b in positions:
        line = LineConfig(warmup_steps=dcfg.warmup_steps, bottleneck_index=int(b))
        lp = throughput_lp(line.service_rates(), line.arrival_rate)
        runs = [simulate_line(line, dcfg.run_steps, seed0 + 1000 * int(b) + r).queues
                for r in progress(range(n_runs), desc=f"{desc} S{int(b) + 1}")]
        for nm in normalizations:
            sc = score_runs(runs, diff, lstm, mean, std, fcfg, dcfg, nm, seed0 + int(b))
            for d in DETECTORS:
                out[nm][d].append(sc[d])
            lat[nm].append(sc["residual_s_per_run"])
        truth += [lp.bottleneck] * n_runs
        pos += [int(b)] * n_runs
    return {nm: {"scores": {d: np.concatenate(v) for d, v in out[nm].items()}, "truth": np.array(truth),
                 "position": np.array(pos), "latency_s": np.array(lat[nm])} for nm in normalizations}


def run_detector_study(dcfg: DetectorConfig, fcfg: ForecastConfig, refresh: bool = False) -> dict:
    """The paper's study (n_runs runs of its line) and the six bottleneck positions under both normalizations."""
    trained = train_forecasters(fcfg)

    def compute(work) -> dict:
        torch.set_num_threads(1)
        diff, lstm = load_forecasters(fcfg, trained)

        splits, _ = make_splits(fcfg)
        mean, std = splits.mean, splits.std
        base_line = LineConfig(warmup_steps=dcfg.warmup_steps)
        main = _study(dcfg, fcfg, diff, lstm, mean, std, [base_line.bottleneck_index], dcfg.n_runs, ("train",),
                      dcfg.seed, "paper line")["train"]
        result = {"main_truth": main["truth"], "main_latency_s": main["latency_s"]}
        for d in DETECTORS:
            result[f"main_{d}"] = main["scores"][d]
        result["main_metrics"] = {d: detection_metrics(main["scores"][d], main["truth"], dcfg.flag_ratio)
                                  for d in DETECTORS}
        # latency of one evaluation: all six stations' residuals for one window
        line = LineConfig(warmup_steps=dcfg.warmup_steps)
        tr = simulate_line(line, fcfg.past + fcfg.horizon, dcfg.seed - 1)
        w = make_windows(tr.queues, fcfg.past, fcfg.horizon)
        p1 = torch.tensor((w.past[:1] - mean) / std, dtype=torch.float32)
        f1 = torch.tensor((w.future[:1] - mean) / std, dtype=torch.float32)
        lat1 = []
        for _ in range(5):
            t0 = time.perf_counter()
            station_residuals(diff, p1, f1, fcfg, dcfg.residual_s, dcfg.hutchinson_probes, 0)
            lat1.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        station_residuals(diff, p1, f1, fcfg, dcfg.residual_s, 0, 0)
        result["latency_one_window_s"] = float(np.median(lat1))
        result["latency_one_window_exact_s"] = time.perf_counter() - t0
        pos_metrics = {}
        studies = _study(dcfg, fcfg, diff, lstm, mean, std, range(base_line.n_stations), dcfg.position_runs,
                         ("train", "run"), dcfg.seed + 500_000, "positions")
        for norm, st in studies.items():
            result[f"pos_{norm}_truth"] = st["truth"]
            result[f"pos_{norm}_position"] = st["position"]
            for d in DETECTORS:
                result[f"pos_{norm}_{d}"] = st["scores"][d]
            pos_metrics[norm] = {d: [detection_metrics(st["scores"][d][st["position"] == b],
                                                       st["truth"][st["position"] == b], dcfg.flag_ratio)
                                     for b in range(base_line.n_stations)] for d in DETECTORS}
        result["position_metrics"] = pos_metrics
        return result

    config = {"detector": dcfg.to_dict(), "forecast": fcfg.to_dict()}
    return cached("conwip_detector", config, compute, refresh=refresh)
