"""A small function-valued toy problem for the three substitutions (chapters 04 and 05).

Data: random smooth curves on the grid t_i = i/(t_p - 1), each channel a sum of a few sinusoids with random
frequencies, phases and decaying amplitudes (a distribution that is *not* the Matérn noise prior, so the model
must learn something). Three arms cross the noise and the loss as the paper does: standard DDPM (white noise, MSE),
colored noise with MSE, and the paper's method (colored noise, Cameron-Martin loss, colored reverse noise).
`run_toy` trains them once per (config, source) through the artifact cache and returns samples, loss curves and
the weight files.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from .diffusion import NoiseSchedule, ddpm_sample
from .errors import check_fields, check_int
from .experiments import artifacts
from .experiments.config import ExperimentConfig
from .nets import ConditionalUnet1D, count_parameters
from .noise import GaussianNoise, NoiseSpec, noise_law
from .training import train_denoiser

ARMS = {  # name: (training/reverse noise, loss)
    "white+MSE": ("white", "mse"),
    "colored+MSE": ("colored", "mse"),
    "colored+CM": ("colored", "cm"),
}


def sinusoid_curves(n: int, t_p: int = 16, d: int = 2, n_terms: int = 3, seed: int = 0,
                    scale: float = 0.45) -> torch.Tensor:
    """n curves (n, t_p, d): x_j(t) = scale sum_k a_k sin(2 pi f_k t + phi_k), a_k ~ N(0, (1/k)^2), f_k ~ U(0.2, 1) k.

    The default scale keeps the curves inside [-1, 1] with high probability (values are clipped there), as
    Diffusion Policy normalizes actions to [-1, 1] and clips the predicted clean sample at 1 while sampling.
    """
    if n < 1 or t_p < 2 or d < 1 or n_terms < 1:
        raise ValueError(f"need n >= 1, t_p >= 2, d >= 1, n_terms >= 1; got {n}, {t_p}, {d}, {n_terms}")
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, t_p)
    k = np.arange(1, n_terms + 1)
    a = rng.normal(size=(n, d, n_terms)) / k
    f = rng.uniform(0.2, 1.0, size=(n, d, n_terms)) * k
    phi = rng.uniform(0, 2 * np.pi, size=(n, d, n_terms))
    x = scale * (a[..., None] * np.sin(2 * np.pi * f[..., None] * t + phi[..., None])).sum(2)  # (n, d, t_p)
    x = np.clip(x, -1.0, 1.0)
    return torch.tensor(x.transpose(0, 2, 1), dtype=torch.float32)


@dataclass(frozen=True)
class ToyDiffusionConfig(ExperimentConfig):
    """Sizes of the toy experiment; `paper` uses Diffusion Policy's network and a long run (never run here)."""

    t_p: int = 16
    d: int = 2
    n_train: int = 2048
    steps: int = 500
    batch_size: int = 64
    lr: float = 2e-3
    down_dims: tuple = (16, 32)
    step_embed_dim: int = 16
    length_scale: float = 0.3
    n_samples: int = 256
    clip_sample: float = 1.0
    seed: int = 0
    SIZES: ClassVar[dict] = {
        "ci": dict(n_train=256, steps=20, n_samples=32),
        "book": {},
        "paper": dict(n_train=20000, steps=100_000, batch_size=256, lr=1e-4, down_dims=(256, 512, 1024),
                      step_embed_dim=128, n_samples=1000),
    }

    def __post_init__(self):  # NaN or inf in a field would train to NaN
        check_fields(self, zero_ok=("seed", "clip_sample"))
        check_int("t_p", self.t_p, 2)


def make_noise(kind: str, cfg: ToyDiffusionConfig) -> GaussianNoise:
    """The toy's noise of `kind` ('white' or 'colored': Matérn-3/2 of the config's length scale, sigma^2 = 1)."""
    return noise_law(NoiseSpec(kind, cfg.t_p, length_scale=cfg.length_scale))


def make_model(cfg: ToyDiffusionConfig) -> ConditionalUnet1D:
    return ConditionalUnet1D(cfg.d, 0, cfg.step_embed_dim, cfg.down_dims, kernel_size=5)


def load_arm(result: dict, arm: str, cfg: ToyDiffusionConfig) -> ConditionalUnet1D:
    """The trained network of `arm` from a `run_toy` result (weights loaded safely)."""
    model = make_model(cfg)
    artifacts.load_state_dict(model, Path(result["_dir"]) / f"{arm.replace('+', '_')}.pt")
    return model.eval()


def run_toy(cfg: ToyDiffusionConfig, refresh: bool = False) -> dict:
    """Train the three arms and sample from each (cached). Keys: data, samples/<arm>, loss/<arm>, n_params,
    and samples/colored+CM@white-reverse (the CM model sampled with white reverse noise: substitution III off)."""

    def compute(work: Path) -> dict:
        torch.manual_seed(cfg.seed)
        sch = NoiseSchedule()
        data = sinusoid_curves(cfg.n_train, cfg.t_p, cfg.d, seed=cfg.seed)
        out = {"data": data[: cfg.n_samples].numpy()}
        for i, (arm, (kind, loss)) in enumerate(ARMS.items()):
            nz = make_noise(kind, cfg)
            torch.manual_seed(cfg.seed + i)
            model = make_model(cfg)
            out["n_params"] = count_parameters(model)
            hist = train_denoiser(model, data, nz, sch, loss=loss, steps=cfg.steps, batch_size=cfg.batch_size,
                                  lr=cfg.lr, seed=cfg.seed + i, progress_desc=f"toy {arm}")
            artifacts.save_state_dict(model, work / f"{arm.replace('+', '_')}.pt")
            g = torch.Generator().manual_seed(cfg.seed + 100)
            out[f"samples/{arm}"] = ddpm_sample(model, (cfg.n_samples, cfg.t_p, cfg.d), nz, sch, generator=g,
                                                 clip_sample=cfg.clip_sample).numpy()
            out[f"loss/{arm}"] = np.asarray(hist)
            if arm == "colored+CM":
                g = torch.Generator().manual_seed(cfg.seed + 100)
                out[f"samples/{arm}@white-reverse"] = ddpm_sample(
                    model, (cfg.n_samples, cfg.t_p, cfg.d), nz, sch, generator=g, clip_sample=cfg.clip_sample,
                    reverse_noise=make_noise("white", cfg)).numpy()
        return out

    return artifacts.cached("toy_diffusion", cfg, compute, refresh=refresh)


# ------------------------------------------------------------------------------------- sample statistics
def roughness(x) -> float:
    """Mean squared second difference per point, times (t_p - 1)^4 (a discrete ``int |x''|^2 dt``, grid-independent)."""
    x = np.asarray(x, dtype=float)
    h = 1.0 / (x.shape[1] - 1)
    return float(np.mean(np.diff(x, n=2, axis=1) ** 2) / h**4 * h * (x.shape[1] - 2))


def mode_energy(x, noise: GaussianNoise) -> np.ndarray:
    """Mean energy of samples in each eigenvector of the noise covariance (descending eigenvalue), per mode."""
    lam, U = np.linalg.eigh(noise.cov.numpy())
    U = U[:, ::-1]
    c = np.einsum("tk,ntd->nkd", U, np.asarray(x, dtype=float))
    return (c**2).mean(axis=(0, 2))


def cm_norm_sq(x, noise: GaussianNoise) -> np.ndarray:
    """Squared discrete Cameron-Martin norm ||L^{-1} x||^2 per sample (summed over channels), float64."""
    xt = torch.as_tensor(np.asarray(x), dtype=torch.float64)
    return (noise.to(torch.float64).whiten(xt) ** 2).sum((-2, -1)).numpy()
