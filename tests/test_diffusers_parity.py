"""Parity with Hugging Face diffusers (the schedulers Diffusion Policy uses): the squared-cosine schedule, one
DDPM / DDIM step and whole white-noise DDPM / DDIM chains, on the same inputs and noise draws, against
``DDPMScheduler`` / ``DDIMScheduler`` (epsilon prediction, x0_hat clipped to [-1, 1] or not).

diffusers keeps its tables in float32, ours in float64, so the schedules agree to float32 rounding (the first
test). The steps are then compared in float64: diffusers' step formulas on its betas recomputed in float64 (the
same squared-cosine values, unrounded) and float64 inputs agree with ours to ~1e-12, far inside the 1e-6 asked of
them (in float32, diffusers' beta_t = 1 - abar_t / abar_{t-1} alone loses ~1e-4 of beta_1).
"""
import math

import numpy as np
import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler

from bkediff_minimal.diffusion import NoiseSchedule, ddim_sample, ddim_timesteps, ddpm_sample, posterior, predict_x0
from bkediff_minimal.noise import WhiteNoise

N, SHAPE, TOL = 100, (4, 16, 2), 1e-6
F64 = torch.float64


def _float64(s):
    """diffusers' scheduler with its tables in float64: betas_for_alpha_bar's values before the float32 cast (which
    the schedule test compares with diffusers' float32 table), alphas and their products as diffusers forms them."""
    s.betas = torch.tensor([min(1 - _abar((i + 1) / N) / _abar(i / N), 0.999) for i in range(N)], dtype=F64)
    s.alphas = 1.0 - s.betas
    s.alphas_cumprod = torch.cumprod(s.alphas, dim=0)
    s.one = torch.tensor(1.0, dtype=F64)
    if hasattr(s, "final_alpha_cumprod"):
        s.final_alpha_cumprod = torch.as_tensor(s.final_alpha_cumprod, dtype=F64)
    return s


def _abar(u: float) -> float:
    return math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2  # diffusers' alpha_bar_fn for "cosine"


def _ddpm(clip: bool, variance: str = "fixed_small") -> DDPMScheduler:
    s = DDPMScheduler(num_train_timesteps=N, beta_schedule="squaredcos_cap_v2", clip_sample=clip,
                      prediction_type="epsilon", variance_type=variance)
    s.set_timesteps(N)
    return _float64(s)


def _ddim() -> DDIMScheduler:
    s = DDIMScheduler(num_train_timesteps=N, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                      set_alpha_to_one=True, steps_offset=0, prediction_type="epsilon", timestep_spacing="leading")
    s.set_timesteps(10)
    return _float64(s)


def _close(ours: torch.Tensor, ref: torch.Tensor) -> None:
    err = float((ours - ref).abs().max())
    assert err <= TOL, f"max |ours - diffusers| = {err:.3g}"


def _inputs(seed: int):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(SHAPE, generator=g, dtype=F64), torch.randn(SHAPE, generator=g, dtype=F64)  # x_t, eps


def _eps_model(x, t, cond=None):
    return torch.tanh(x) * 0.5 + 0.1 * t.view(-1, 1, 1).to(x.dtype) / N


def test_squared_cosine_and_linear_schedules_match_diffusers():
    ours = NoiseSchedule(N, "squaredcos_cap_v2")
    ref = DDPMScheduler(num_train_timesteps=N, beta_schedule="squaredcos_cap_v2")
    np.testing.assert_allclose(ours.betas.numpy(), ref.betas.double().numpy(), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(ours.alphas_cumprod.numpy(), ref.alphas_cumprod.double().numpy(), rtol=2e-6,
                               atol=1e-9)
    assert float(ours.betas[-1]) == pytest.approx(0.999)  # the cap max_beta, as betas_for_alpha_bar
    lin = NoiseSchedule(N, "linear")
    ref_lin = DDPMScheduler(num_train_timesteps=N, beta_schedule="linear", beta_start=1e-4, beta_end=2e-2)
    np.testing.assert_allclose(lin.betas.numpy(), ref_lin.betas.double().numpy(), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("t", [99, 60, 10, 1, 0])
@pytest.mark.parametrize("clip", [True, False])
def test_one_ddpm_step_matches_diffusers(t, clip):
    sch, ref = NoiseSchedule(N), _ddpm(clip)
    x, eps = _inputs(t)
    out = ref.step(eps, t, x, generator=torch.Generator().manual_seed(1000 + t))
    z = torch.randn(SHAPE, generator=torch.Generator().manual_seed(1000 + t), dtype=F64)  # the same draw
    x0 = predict_x0(x, eps, t, sch)
    x0 = x0.clamp(-1, 1) if clip else x0
    mu, var = posterior(x, x0, t, sch)
    _close(x0, out.pred_original_sample)
    _close(mu + var**0.5 * z if t > 0 else mu, out.prev_sample)


@pytest.mark.parametrize("variance", ["fixed_small", "fixed_large"])
def test_ddpm_chain_matches_the_diffusers_loop(variance):
    """`ddpm_sample` with white noise against the diffusers loop: same x_T, eps model and noise generator, for
    both of DDPM's reverse variances (diffusers' ``variance_type``)."""
    sch, ref = NoiseSchedule(N), _ddpm(True, variance)
    x_T = torch.randn(SHAPE, generator=torch.Generator().manual_seed(0), dtype=F64)
    ours = ddpm_sample(_eps_model, SHAPE, WhiteNoise(16, dtype=F64), sch, x_T=x_T, clip_sample=1.0, dtype=F64,
                       generator=torch.Generator().manual_seed(7), variance=variance)
    g, x = torch.Generator().manual_seed(7), x_T.clone()
    for t in ref.timesteps:
        x = ref.step(_eps_model(x, torch.full((SHAPE[0],), int(t))), int(t), x, generator=g).prev_sample
    _close(ours, x)


@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_ddim_step_and_chain_match_diffusers(eta):
    sch, ref = NoiseSchedule(N), _ddim()
    steps = ddim_timesteps(sch, 10, "leading")
    assert [int(t) for t in ref.timesteps] == steps
    # one step, from step 60 to 50, by the formula `ddim_sample` implements
    k = 3
    x, e = _inputs(5)
    out = ref.step(e, steps[k], x, eta=eta, generator=torch.Generator().manual_seed(3))
    z = torch.randn(SHAPE, generator=torch.Generator().manual_seed(3), dtype=F64)
    a_t, a_prev = float(sch.alphas_cumprod[steps[k]]), float(sch.alphas_cumprod[steps[k + 1]])
    var = eta**2 * (1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev)
    x0 = predict_x0(x, e, steps[k], sch).clamp(-1, 1)
    step = a_prev**0.5 * x0 + max(1 - a_prev - var, 0.0) ** 0.5 * e + var**0.5 * z
    _close(step, out.prev_sample)
    # the whole chain
    x_T = torch.randn(SHAPE, generator=torch.Generator().manual_seed(1), dtype=F64)
    ours = ddim_sample(_eps_model, SHAPE, WhiteNoise(16, dtype=F64), sch, num_inference_steps=10, eta=eta,
                       clip_sample=1.0, x_T=x_T, dtype=F64, generator=torch.Generator().manual_seed(9))
    g, x = torch.Generator().manual_seed(9), x_T.clone()
    for t in ref.timesteps:
        x = ref.step(_eps_model(x, torch.full((SHAPE[0],), int(t))), int(t), x, eta=eta, generator=g).prev_sample
    _close(ours, x)


@pytest.mark.parametrize("t", [99, 40, 1])
def test_the_two_reverse_variances_are_diffusers_fixed_small_and_fixed_large(t):
    sch = NoiseSchedule(N)
    for kind in ("fixed_small", "fixed_large"):
        ref = _ddpm(False, kind)
        assert float(sch.reverse_variance(kind)[t]) == pytest.approx(float(ref._get_variance(t)), rel=1e-9)
    with pytest.raises(ValueError, match="variance"):
        sch.reverse_variance("learned")
