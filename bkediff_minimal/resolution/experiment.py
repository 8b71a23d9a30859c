"""The experiment of chapter 06 (cached): affine FNOs trained at one resolution in every arm and sampled at many,
the same arms trained at each resolution with the same budget, the exact denoiser as the ceiling, nonlinear FNOs
on the mixture (claim T7, decided by `claims.theory.t7`)."""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from ..diffusion import NoiseSchedule, ddpm_sample
from ..experiments import artifacts
from ..experiments.config import ExperimentConfig
from ..kernels import time_grid
from ..nets.fno import FNO1d
from ..spectra import gaussian_kl, mercer_spectrum, quadrature_weights
from ..training import train_denoiser
from .distances import cm_norm_per_entry, energy_distance, gaussian_distances, mode_variances
from .exact import affine_maps, exact_denoiser, exact_maps, level_law, sampler_law
from .girsanov import girsanov_bound, model_losses
from .laws import MAIN_TARGET, TARGETS, GPLaw, GPMixture, make_noise

# ------------------------------------------------------------------------------------------ the experiment
#: The arms, name -> (forward and reverse noise, loss, what the network outputs).
ARMS = {
    "white+MSE": ("white", "mse", "eta"),
    "colored+MSE": ("colored", "mse", "eta"),
    "colored+CM": ("colored", "cm", "eta"),
    "colored+CM-xi": ("colored", "cm", "xi"),
}


class XiOutput(nn.Module):
    """The xi-parameterization eta_hat = L xi_hat: the network predicts the white draw xi and the grid's Cholesky
    factor L of the colored noise colors it (with the CM loss, ||L^{-1}(L xi_hat - eta)||^2 = ||xi_hat - xi||^2).
    L is that of the input's grid, so the composite is defined on any grid, but xi_hat is a grid object."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond=None) -> torch.Tensor:
        return make_noise("colored", x.shape[-2]).color(self.net(x, t, cond))


@dataclass(frozen=True)
class ResolutionConfig(ExperimentConfig):
    """Sizes of chapter 06's experiment. The networks are `FNO1d`s: affine in x (``layers`` spectral layers,
    no activation) on the Gaussian target, so their samplers' laws are exact; with GELU on the mixture."""

    train_tp: int = 16
    sample_tps: tuple = (8, 16, 32, 64, 128)
    target: str = MAIN_TARGET
    ceiling_targets: tuple = tuple(TARGETS)
    arms: tuple = tuple(ARMS)
    width: int = 16
    modes: int = 8
    layers: int = 1
    mix_modes: bool = True
    time_dim: int = 32
    steps: int = 1500
    batch_size: int = 128
    lr: float = 1e-3
    n_train: int = 65536
    per_resolution: bool = True
    per_resolution_arms: tuple = ("white+MSE", "colored+CM", "colored+CM-xi")
    n_tv: int = 20000
    mixture_arms: tuple = ("white+MSE", "colored+CM")
    mixture_width: int = 32
    mixture_layers: int = 2
    mixture_steps: int = 2000
    mixture_samples: int = 1000
    n_paths: int = 4
    seed: int = 0
    SIZES: ClassVar[dict] = {
        "ci": dict(sample_tps=(8, 16, 32), steps=40, n_train=512, n_tv=2000, mixture_steps=40, mixture_samples=200,
                   mixture_arms=("colored+CM",)),
        "book": {},
        "full": dict(sample_tps=(8, 16, 32, 64, 128, 256), steps=6000, batch_size=256, mixture_steps=8000,
                     mixture_samples=4000, n_tv=100000),
        "paper": dict(sample_tps=(8, 16, 32, 64, 128, 256), width=64, modes=16, steps=50_000, batch_size=256,
                      lr=1e-3, n_train=100_000, mixture_width=128, mixture_layers=4, mixture_steps=100_000,
                      mixture_samples=10_000, n_tv=200_000),
    }


def make_model(cfg: ResolutionConfig, arm: str, affine: bool = True) -> nn.Module:
    """The arm's network: an `FNO1d` (affine or GELU), wrapped in `XiOutput` for a xi-parameterized arm."""
    if affine:
        net = FNO1d(1, cfg.width, cfg.modes, cfg.layers, cfg.time_dim, activation=None, mix_modes=cfg.mix_modes)
    else:
        net = FNO1d(1, cfg.mixture_width, cfg.modes, cfg.mixture_layers, cfg.time_dim, activation="gelu",
                    mix_modes=cfg.mix_modes)
    return XiOutput(net) if ARMS[arm][2] == "xi" else net


def train_arm(cfg: ResolutionConfig, arm: str, data: torch.Tensor, schedule: NoiseSchedule, seed: int,
              affine: bool = True, steps: int | None = None) -> tuple[nn.Module, list[float]]:
    """Train `arm` on `data` (n, t_p, 1) with the library's training loop (`training.train_denoiser`)."""
    kind, loss, _ = ARMS[arm]
    torch.manual_seed(seed)
    model = make_model(cfg, arm, affine)
    hist = train_denoiser(model, data, make_noise(kind, data.shape[1]), schedule, loss=loss,
                          steps=cfg.steps if steps is None else steps, batch_size=cfg.batch_size, lr=cfg.lr,
                          seed=seed, progress_desc=f"06 {arm} @ t_p={data.shape[1]}")
    return model.eval(), hist


def evaluate_affine(G, c, law: GPLaw, kind: str, schedule: NoiseSchedule, n_mc: int = 0, seed: int = 0) -> dict:
    """Every measurement of one affine sampler at one resolution: distances of its exact output law to the data
    ('kl_dm', 'tv', ...), the Girsanov bound ('g_*'), its losses ('loss_*'), the CM norm per entry of its samples
    and of the data under the colored C ('cm_model', 'cm_data'), its mode variances ('modes', an array), and the
    KL and TV of the same sampler with DDPM's other reverse variance beta_t ('kl_dm_large', 'tv_large',
    'tv_large_se'; the rest is with beta_tilde_t)."""
    n = G.shape[-1]
    nz = make_noise(kind, n, torch.float64)
    grid = time_grid(n)
    m, S = law.mean_on(grid), law.cov_on(grid)
    lw = sampler_law(G, c, nz, schedule)
    mu, P = lw["mean"].numpy(), lw["cov"].numpy()
    row = gaussian_distances(m, S, mu, P, n_mc=n_mc, seed=seed)
    large = sampler_law(G, c, nz, schedule, variance="fixed_large")
    dl = gaussian_distances(m, S, large["mean"].numpy(), large["cov"].numpy(), n_mc=n_mc, seed=seed)
    row.update({new: dl[k] for k, new in (("kl_dm", "kl_dm_large"), ("tv", "tv_large"), ("tv_se", "tv_large_se"))
                if k in dl})
    g = girsanov_bound(G, c, law, nz, schedule, level0=lw)
    row.update({f"g_{k}": g[k] for k in ("prior", "disc", "score", "bound", "lhs", "pinsker")})
    row.update({f"loss_{k}": v for k, v in model_losses(G, c, law, nz, schedule).items()})
    cn = make_noise("colored", n, torch.float64)
    row["cm_model"], row["cm_data"] = cm_norm_per_entry(mu, P, cn), cm_norm_per_entry(m, S, cn)
    row["modes"] = mode_variances(P, mercer_spectrum(S, grid))
    return row


def model_maps(model: nn.Module, t_p: int, schedule: NoiseSchedule) -> tuple[torch.Tensor, torch.Tensor]:
    """`affine_maps` of a trained network, evaluated in float64 (a copy of the model)."""
    m64 = copy.deepcopy(model).double().eval()
    return affine_maps(m64, t_p, schedule)


def _sample_paths(eps_model, t_p: int, kind: str, schedule: NoiseSchedule, n: int, seed: int,
                  dtype=torch.float32) -> np.ndarray:
    """n DDPM samples (n, t_p) of `eps_model` with the arm's noise on the grid of size t_p."""
    g = torch.Generator().manual_seed(int(seed))
    x = ddpm_sample(eps_model, (int(n), int(t_p), 1), make_noise(kind, t_p, dtype), schedule, generator=g,
                    dtype=dtype)
    return x[..., 0].to(torch.float64).numpy()


def _cm_per_entry(x: np.ndarray) -> np.ndarray:
    """Discrete CM norm per grid point of each sample under the colored C: ||L^{-1} x||^2 / n."""
    nz = make_noise("colored", x.shape[1], torch.float64)
    return (nz.whiten(torch.as_tensor(x)[..., None]) ** 2).sum((-2, -1)).numpy() / x.shape[1]


def run_resolution(cfg: ResolutionConfig, refresh: bool = False) -> dict:
    """Chapter 06's experiment (cached). Keys, each an array over ``cfg.sample_tps`` unless stated:

    * ``ceiling/<target>/<noise>/<metric>``: the exact denoiser on the `TARGETS` laws of ``cfg.ceiling_targets``,
      white and colored noise:
      'kl_dm', 'kl_md', 'tv_low', 'tv_high', 'kl_prior' (KL(data || N(0, C)), the data law against the noise law),
      'kl0' (KL at level 0, before the final denoising step);
    * ``exact_large/colored/<metric>``: the exact denoiser, colored noise, with the reverse variance beta_t
      (`gaussian_distances` with the Monte Carlo TV; everything else is with beta_tilde_t);
    * ``<series>/<metric>`` for the main target and series ``exact/<noise>`` (the ceiling), ``train<t>/<arm>``
      (trained at t_p = cfg.train_tp, sampled at every resolution) and ``atres/<arm>`` (trained and sampled at
      each resolution, ``cfg.per_resolution`` arms): every `evaluate_affine` metric (TV by Monte Carlo with 'tv_se');
      ``modes/<series>@<t_p>`` the mode variances and ``paths/<series>@<t_p>`` sample paths; ``loss/<arm>`` the
      training loss of each arm at cfg.train_tp;
    * ``mix/<series>/<metric>`` for the mixture: 'energy', 'energy_se' (L^2 energy distance to fresh data samples),
      'cm' (mean CM norm per entry) for ``exact``, ``data`` (a second data sample: the Monte Carlo floor) and the
      GELU FNOs ``train<t>/<arm>``; ``mixproj/<series>@<t_p>`` the coefficients <x, sqrt(2) sin(pi t)>.
    """

    def compute(work: Path) -> dict:
        sch = NoiseSchedule()
        tps = [int(n) for n in cfg.sample_tps]
        out: dict = {"sample_tps": np.array(tps)}
        nan = lambda: np.full(len(tps), np.nan)

        def store(series: str, i: int, row: dict) -> None:
            for k, v in row.items():
                if k == "modes":
                    out[f"modes/{series}@{tps[i]}"] = np.asarray(v)
                else:
                    out.setdefault(f"{series}/{k}", nan())[i] = v

        # 1. the ceiling on every target, white and colored noise (closed form)
        for name in cfg.ceiling_targets:
            law = TARGETS[name]
            for kind in ("white", "colored"):
                for i, n in enumerate(tps):
                    nz = make_noise(kind, n, torch.float64)
                    grid = time_grid(n)
                    m, S = law.mean_on(grid), law.cov_on(grid)
                    lw = sampler_law(*exact_maps(law, nz, sch), nz, sch)
                    d = gaussian_distances(m, S, lw["mean"].numpy(), lw["cov"].numpy())
                    m0, S0 = level_law(law, nz, sch, 0)
                    row = {k: d[k] for k in ("kl_dm", "kl_md", "tv_low", "tv_high")}
                    row["kl_prior"] = gaussian_kl(S, nz.cov.numpy(), m, None)
                    row["kl0"] = gaussian_kl(S0, lw["cov0"].numpy(), m0, lw["mean0"].numpy())
                    store(f"ceiling/{name}/{kind}", i, row)

        # 2. the main target: the exact denoiser with every measurement, then the trained arms
        law = TARGETS[cfg.target]
        for kind in ("white", "colored"):
            for i, n in enumerate(tps):
                G, c = exact_maps(law, make_noise(kind, n, torch.float64), sch)
                store(f"exact/{kind}", i, evaluate_affine(G, c, law, kind, sch, cfg.n_tv, seed=cfg.seed + n))
                out[f"paths/exact/{kind}@{n}"] = _sample_paths(exact_denoiser(law, make_noise(kind, n, torch.float64),
                                                                              sch), n, kind, sch, cfg.n_paths,
                                                               cfg.seed, torch.float64)
        # the exact denoiser with DDPM's other reverse variance, beta_t (claim T7 reads both)
        for i, n in enumerate(tps):
            nz = make_noise("colored", n, torch.float64)
            grid = time_grid(n)
            lw = sampler_law(*exact_maps(law, nz, sch), nz, sch, variance="fixed_large")
            store("exact_large/colored", i, gaussian_distances(law.mean_on(grid), law.cov_on(grid),
                                                               lw["mean"].numpy(), lw["cov"].numpy(), n_mc=cfg.n_tv,
                                                               seed=cfg.seed + n))
        for n in tps:
            out[f"paths/data@{n}"] = law.sample(cfg.n_paths, n, seed=cfg.seed + 1)[..., 0].double().numpy()
        data = {n: law.sample(cfg.n_train, n, seed=cfg.seed + 10 + n) for n in tps}
        train = f"train{cfg.train_tp}"
        for j, arm in enumerate(cfg.arms):
            kind = ARMS[arm][0]
            model, hist = train_arm(cfg, arm, data[cfg.train_tp], sch, seed=cfg.seed + j)
            artifacts.save_state_dict(model, work / f"{arm}@{cfg.train_tp}.pt")
            out[f"loss/{arm}"] = np.asarray(hist)
            for i, n in enumerate(tps):
                G, c = model_maps(model, n, sch)
                store(f"{train}/{arm}", i, evaluate_affine(G, c, law, kind, sch, cfg.n_tv, seed=cfg.seed + n))
                with torch.no_grad():
                    out[f"paths/{train}/{arm}@{n}"] = _sample_paths(model, n, kind, sch, cfg.n_paths, cfg.seed)
            if cfg.per_resolution and arm in cfg.per_resolution_arms:
                for i, n in enumerate(tps):
                    m_n = model if n == cfg.train_tp else train_arm(cfg, arm, data[n], sch, seed=cfg.seed + j)[0]
                    G, c = model_maps(m_n, n, sch)
                    store(f"atres/{arm}", i, evaluate_affine(G, c, law, kind, sch, cfg.n_tv, seed=cfg.seed + n))

        # 3. the mixture: exact sampler (Monte Carlo), GELU FNOs trained at train_tp, energy distances
        mix = GPMixture()
        M = int(cfg.mixture_samples)
        phi1 = lambda x: x @ (math.sqrt(2) * np.sin(np.pi * time_grid(x.shape[1])) * quadrature_weights(
            time_grid(x.shape[1])))
        samples: dict[str, dict[int, np.ndarray]] = {"exact": {}, "data": {}}
        for n in tps:
            samples["data"][n] = mix.sample(M, n, seed=cfg.seed + 2000 + n)[..., 0].double().numpy()
            samples["exact"][n] = _sample_paths(mix.eps(make_noise("colored", n, torch.float64), sch), n, "colored",
                                                sch, M, cfg.seed + 3000 + n, torch.float64)
        mix_data = mix.sample(cfg.n_train, cfg.train_tp, seed=cfg.seed + 4000)
        for j, arm in enumerate(cfg.mixture_arms):
            model, hist = train_arm(cfg, arm, mix_data, sch, seed=cfg.seed + 50 + j, affine=False,
                                    steps=cfg.mixture_steps)
            artifacts.save_state_dict(model, work / f"mixture_{arm}@{cfg.train_tp}.pt")
            out[f"mixloss/{arm}"] = np.asarray(hist)
            with torch.no_grad():
                samples[f"{train}/{arm}"] = {n: _sample_paths(model, n, ARMS[arm][0], sch, M, cfg.seed + 5000 + n)
                                             for n in tps}
        for i, n in enumerate(tps):
            ref = mix.sample(M, n, seed=cfg.seed + 6000 + n)[..., 0].double().numpy()
            for series, by_n in samples.items():
                x = by_n[n]
                ok = np.isfinite(x).all(1)
                e, se = energy_distance(x[ok], ref) if ok.sum() > 10 else (np.nan, np.nan)
                for k, v in (("energy", e), ("energy_se", se), ("cm", float(np.mean(_cm_per_entry(x[ok])))),
                             ("finite", float(ok.mean()))):
                    out.setdefault(f"mix/{series}/{k}", nan())[i] = v
                out[f"mixproj/{series}@{n}"] = phi1(x[ok])
                out[f"mixpaths/{series}@{n}"] = x[: cfg.n_paths]
        return out

    return artifacts.cached("resolution", cfg, compute, refresh=refresh)
