"""Forecasters: training lowers the validation loss, sample paths have the documented shape, metrics are right."""
import dataclasses

import numpy as np
import pytest
import torch

from bkediff_minimal.conwip.configs import ForecastConfig
from bkediff_minimal.conwip.datasets import split_windows
from bkediff_minimal.conwip.forecast_eval import event_metrics, rmse_metrics, sample_paths
from bkediff_minimal.conwip.forecasters import train_infdiff, train_lstm


def _toy_splits():
    # six "queues": phase-shifted sinusoids plus noise, so the future is predictable from the past
    rng = np.random.default_rng(0)
    t = np.arange(3000)[:, None]
    q = 5 + 3 * np.sin(2 * np.pi * t / 40 + np.arange(6)[None]) + 0.3 * rng.standard_normal((3000, 6))
    return split_windows(q, past=8, horizon=16, eval_stride=8)


def _cfg(**kw):
    base = ForecastConfig.for_profile("ci")
    return dataclasses.replace(base, **{"val_every": 50, "n_val": 64, **kw})


def test_lstm_learns_the_toy_series():
    splits = _toy_splits()
    model, info = train_lstm(_cfg(lstm_steps=200), splits)
    h = info["history"]["val"]
    # the z-scored series has unit variance: forecasting its mean would score an MSE of about 1
    assert h[-1] < 0.1 and info["best_val"] == min(h)


def test_infdiff_trains_and_samples():
    splits = _toy_splits()
    cfg = _cfg(train_steps=100)
    model, info = train_infdiff(cfg, splits)
    h = info["history"]["val"]
    assert len(h) == 2 and info["best_val"] == min(h) and h[-1] < h[0]
    past = torch.tensor(splits.normalize(splits.test.past[:3]), dtype=torch.float32)
    paths = sample_paths(model, past, cfg, n_samples=5, seed=0)
    assert paths.shape == (3, 5, 16, 6) and torch.isfinite(paths).all()
    again = sample_paths(model, past, cfg, n_samples=5, seed=0)
    assert torch.equal(paths, again)  # seeded
    with pytest.raises(ValueError, match="sampler"):
        sample_paths(model, past, cfg, n_samples=1, sampler="euler")


def test_metrics_on_known_values():
    splits = _toy_splits()
    truth = np.random.default_rng(1).normal(size=(10, 16, 6))
    pred = truth + 2.0
    m = rmse_metrics(pred, truth, splits, wip_cap=20)
    assert m["rmse"] == pytest.approx(2.0) and m["rmse_over_cap"] == pytest.approx(0.1)
    np.testing.assert_allclose(m["rmse_per_station"], 2.0)
    e = event_metrics(np.array([1, 1, 0, 0], bool), np.array([1, 0, 1, 0], bool))
    assert e["recall"] == 0.5 and e["precision"] == 0.5 and e["base_rate"] == 0.5


def test_mode_errors_of_an_identity_predictor():
    # eps_hat(x_t) = x_t is exact at the last step (x_t = eta up to sqrt(abar) ~ 5e-4) and wrong at small t
    from bkediff_minimal.conwip.diagnostics import mode_errors
    from bkediff_minimal.conwip.forecasters import forecast_noise
    from bkediff_minimal.diffusion import NoiseSchedule

    cfg = _cfg()
    noise, schedule = forecast_noise(cfg), NoiseSchedule(cfg.diffusion_steps)
    fut = torch.randn(256, 16, 6, generator=torch.Generator().manual_seed(123))  # not the noise seed
    past = torch.zeros(256, 8, 6)
    err = mode_errors(lambda x, t, c: x, past, fut, noise, schedule, steps=(0, 99))
    assert err.shape == (2, 16)
    assert err[1].max() < 1e-3
    assert err[0].min() > 0.9  # at t = 0 the input is almost all data: error (var x0 + lambda) / lambda
