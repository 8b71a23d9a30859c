"""Experiment configs of the three CONWIP chapters, one size per profile (docs/DESIGN.md, "Profiles").

The line itself is `LineConfig` at its defaults (the paper's line) with the config's ``warmup_steps``
(``cfg.line_config()``); its defaults live in ``line.py``, whose source is part of every cache key.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ..errors import check_fields
from ..experiments.config import ExperimentConfig
from .line import LineConfig


@dataclass(frozen=True)
class LineStudyConfig(ExperimentConfig):
    """The line chapter: a long run for the figures and Little's law, the MVA sweep, the benchmark."""

    warmup_steps: int = 200
    n_steps: int = 20_000  # the run shown and checked with Little's law
    mva_steps: int = 10_000  # per WIP level of the MVA sweep
    mva_caps: tuple = (1, 2, 4, 6, 8, 12, 16, 20)
    bench_steps: int = 100_000  # the steps-per-second benchmark
    seed: int = 0
    def line_config(self, **changes) -> LineConfig:
        return LineConfig(warmup_steps=self.warmup_steps, **changes)

    def __post_init__(self):
        check_fields(self, zero_ok=("warmup_steps", "seed"))

    SIZES: ClassVar[dict] = {
        "ci": dict(n_steps=2_000, mva_steps=1_000, mva_caps=(1, 4, 20), bench_steps=2_000),
        "book": {},
        "paper": dict(n_steps=500_000, mva_steps=100_000, bench_steps=500_000),
    }


@dataclass(frozen=True)
class ForecastConfig(ExperimentConfig):
    """WIP forecasting: one long run split by time, an InfDiff forecaster and an LSTM on the same windows."""

    warmup_steps: int = 200
    n_steps: int = 40_000  # simulated snapshots (the paper: 500,000)
    seed: int = 0
    past: int = 8
    horizon: int = 16
    eval_stride: int = 8  # validation / test windows every 8 snapshots
    # InfDiff: ConditionalUnet1D + Matérn-3/2 colored noise + Cameron-Martin loss
    length_scale: float = 0.25
    variance: float = 2.0
    down_dims: tuple = (16, 32)
    kernel_size: int = 5
    step_embed_dim: int = 32
    diffusion_steps: int = 100
    train_steps: int = 1_500  # per diffusion arm (the recorded sweep, `conwip.forecast_sweep`, trains longer)
    batch_size: int = 128
    lr: float = 1e-3  # the paper's CM arm (the network predicts eta)
    lr_xi: float = 1e-3  # the CM arm with the network predicting the white draw xi (eta_hat = L xi_hat)
    lr_mse: float = 1e-3  # colored noise + MSE
    val_every: int = 100
    n_val: int = 1024  # validation windows for the CM loss
    n_samples: int = 16  # sample paths per test window
    ddim_steps: int = 10
    clip_x0: bool = True  # samplers clip the x0 estimate to the physical range [0, WIP cap] (in z units)
    # LSTM baseline (MSE on the same windows)
    lstm_hidden: int = 64
    lstm_layers: int = 2
    lstm_steps: int = 1_500
    lstm_lr: float = 2e-3
    starvation_run: int = 5  # a starvation event: a queue empty at >= 5 consecutive snapshots of the horizon
    train_seed: int = 0
    def line_config(self, **changes) -> LineConfig:
        return LineConfig(warmup_steps=self.warmup_steps, **changes)

    def __post_init__(self):  # NaN or inf in a field would train to NaN or never end
        check_fields(self, zero_ok=("warmup_steps", "seed", "train_seed"))

    SIZES: ClassVar[dict] = {
        "ci": dict(n_steps=4_000, train_steps=30, lstm_steps=30, val_every=15, n_samples=4, ddim_steps=4,
                   eval_stride=16, n_val=128),
        "book": {},
        # the paper: ~8M parameters, 500,000 SimPy steps, 640 epochs of 450k windows on 8 A100s
        "paper": dict(n_steps=500_000, down_dims=(88, 176, 352), step_embed_dim=128, train_steps=200_000,
                      lstm_steps=50_000, lstm_hidden=256, n_samples=64, ddim_steps=20, eval_stride=1, batch_size=256),
    }
