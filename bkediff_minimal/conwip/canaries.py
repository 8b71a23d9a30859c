"""The canary of the recorded forecaster sweep (``results/conwip_forecasters``, `experiments.canary`).

The sweep's own code path in a size that runs in seconds: every forecaster (the paper's CM forecaster, CM
predicting the white draw xi, colored noise + MSE, the LSTM) trained for a few optimizer steps on the `ci` line's
windows with `forecast_sweep.train_run`, then scored on the test windows by `forecast_sweep.evaluate_chosen` (point
forecasts from sampled paths, RMSE, starvation events, the DDPM check). Loaded by file path and run in a fresh
process against any checkout, so it uses absolute imports and only functions the recorded run called.
"""
from __future__ import annotations

import numpy as np

from bkediff_minimal.conwip.configs import ForecastConfig
from bkediff_minimal.conwip.forecast_sweep import METHODS, evaluate_chosen, train_run

CANARY_STEPS = 12  # optimizer steps per forecaster: enough to move every weight, few enough to stay in seconds
TIMING = ("train_s", "wall_s", "time")  # measured times are not outputs


def _numbers(prefix: str, d: dict) -> dict[str, np.ndarray]:
    """The numeric leaves of a nested dict (histories, metrics) as arrays named by their path; times left out."""
    out: dict[str, np.ndarray] = {}
    for k in sorted(d):
        v, name = d[k], f"{prefix}.{k}"
        if k in TIMING or str(k).startswith("_"):
            continue
        if isinstance(v, dict):
            out.update(_numbers(name, v))
        elif isinstance(v, (bool, int, float, list, tuple)) and not isinstance(v, str):
            a = np.asarray(v)
            if a.dtype.kind in "biuf":
                out[name] = a
    return out


def forecaster_canary() -> dict:
    """Stages 'train' (each forecaster's training history and validation/test RMSE) and 'evaluate' (the test
    metrics, events and point forecasts of `evaluate_chosen` on those runs)."""
    cfg = ForecastConfig.for_profile("ci")
    runs = {m: train_run(cfg, m, 1e-3, CANARY_STEPS) for m in METHODS}
    train: dict[str, np.ndarray] = {}
    for m, r in runs.items():
        train.update(_numbers(m, {k: r[k] for k in ("history", "best_val_loss", "val_rmse", "test_rmse", "params")}))
    ev = evaluate_chosen(cfg, runs)
    evaluate = {k: np.asarray(v) for k, v in ev["_arrays"].items()}
    evaluate.update(_numbers("metrics", {k: ev[k] for k in ("metrics", "events", "events_literal", "ddpm",
                                                             "coverage_10_90")}))
    return {"train": train, "evaluate": evaluate}
