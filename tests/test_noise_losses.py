import numpy as np
import pytest
import torch

from bkediff_minimal.kernels import time_grid
from bkediff_minimal.losses import (
    cameron_martin_loss,
    cameron_martin_loss_spectral,
    loss_by_name,
    mixed_loss,
    mse_loss,
)
from bkediff_minimal.noise import ColoredNoise, GaussianNoise, WhiteNoise


def test_colored_noise_empirical_covariance_matches_K():
    noise = ColoredNoise(16, length_scale=0.3, variance=1.0)
    n = 100_000
    x = noise.sample((n, 16, 1), generator=torch.Generator().manual_seed(0)).squeeze(-1).double().numpy()
    emp = x.T @ x / n
    K = noise.K
    # standard error of an empirical covariance entry: sqrt((K_ii K_jj + K_ij^2) / n)
    se = np.sqrt((np.outer(np.diag(K), np.diag(K)) + K**2) / n)
    assert np.max(np.abs(emp - K) / se) < 5.0


def test_channels_are_independent():
    noise = ColoredNoise(8)
    x = noise.sample((50_000, 8, 2), generator=torch.Generator().manual_seed(1)).double()
    cross = (x[:, :, 0].T @ x[:, :, 1] / x.shape[0]).numpy()
    assert np.max(np.abs(cross)) < 5 * np.sqrt(2 / x.shape[0])


def test_color_whiten_roundtrip_and_white_identity():
    noise = ColoredNoise(32, length_scale=0.25, variance=2.0)
    xi = torch.randn(5, 32, 3, dtype=torch.float64)
    torch.testing.assert_close(noise.whiten(noise.color(xi)), xi, atol=1e-9, rtol=0)
    white = WhiteNoise(32)
    torch.testing.assert_close(white.color(xi), xi)
    assert torch.equal(white.cov, torch.eye(32, dtype=torch.float64))


def test_noise_shape_errors():
    noise = ColoredNoise(16)
    with pytest.raises(ValueError, match="t_p=16"):
        noise.sample((4, 15, 2))
    with pytest.raises(ValueError, match="t_p=16"):
        noise.whiten(torch.zeros(4, 8, 2))
    with pytest.raises(ValueError, match="length_scale"):
        ColoredNoise(16, length_scale=-0.3)
    with pytest.raises(ValueError, match="lower triangular"):
        GaussianNoise(np.ones((3, 3)))


def test_cm_loss_equals_precision_quadratic_form():
    noise = ColoredNoise(16)
    g = torch.Generator().manual_seed(2)
    eta = noise.sample((7, 16, 2), generator=g).double()
    eta_hat = eta + 0.1 * torch.randn(7, 16, 2, generator=g, dtype=torch.float64)
    v = (eta_hat - eta).numpy()
    K = noise.K
    ref = np.mean([np.sum(v[b] * np.linalg.solve(K, v[b])) / v[b].size for b in range(7)])
    assert cameron_martin_loss(eta_hat, eta, noise).item() == pytest.approx(ref, rel=1e-9)
    assert cameron_martin_loss_spectral(eta_hat, eta, noise).item() == pytest.approx(ref, rel=1e-6)


def test_whitening_identity():
    # ||L^{-1}(eta_hat - eta)||^2 = ||L^{-1} eta_hat - xi||^2, eta = L xi (docs/DESIGN.md, "Mathematical conventions")
    noise = ColoredNoise(16)
    xi = torch.randn(4, 16, 2, dtype=torch.float64)
    eta = noise.color(xi)
    eta_hat = torch.randn(4, 16, 2, dtype=torch.float64)
    lhs = (noise.whiten(eta_hat - eta) ** 2).sum()
    rhs = ((noise.whiten(eta_hat) - xi) ** 2).sum()
    assert lhs.item() == pytest.approx(rhs.item(), rel=1e-10)


@pytest.mark.parametrize("t_p", [16, 32, 64])
def test_cm_loss_is_accurate_in_float32(t_p):
    noise = ColoredNoise(t_p)
    g = torch.Generator().manual_seed(3)
    eta = noise.sample((64, t_p, 2), generator=g)
    eta_hat = eta + 0.05 * torch.randn(64, t_p, 2, generator=g)  # a white error: the hardest case for CM
    l32 = cameron_martin_loss(eta_hat, eta, noise)
    l64 = cameron_martin_loss(eta_hat.double(), eta.double(), noise)
    assert torch.isfinite(l32)
    assert abs(l32.item() - l64.item()) / l64.item() < 1e-3


def test_cm_equals_mse_for_white_noise_and_mixed_interpolates():
    white, colored = WhiteNoise(16), ColoredNoise(16)
    a, b = torch.randn(3, 16, 2), torch.randn(3, 16, 2)
    assert cameron_martin_loss(a, b, white).item() == pytest.approx(mse_loss(a, b).item(), rel=1e-6)
    cm, mse = cameron_martin_loss(a, b, colored), mse_loss(a, b)
    assert mixed_loss(a, b, colored, 0.0).item() == pytest.approx(mse.item(), rel=1e-6)
    assert mixed_loss(a, b, colored, 1.0).item() == pytest.approx(cm.item(), rel=1e-6)
    assert mixed_loss(a, b, colored, 0.25).item() == pytest.approx(0.25 * cm.item() + 0.75 * mse.item(), rel=1e-5)
    with pytest.raises(ValueError, match="alpha"):
        mixed_loss(a, b, colored, 1.5)
    with pytest.raises(ValueError, match="same shape"):
        mse_loss(a, b[:, :8])
    assert loss_by_name("cm", colored)(a, b).item() == pytest.approx(cm.item())
    with pytest.raises(ValueError, match="loss name"):
        loss_by_name("l1", colored)


def test_cm_loss_weights_rough_errors_more():
    # an error along a rough (high-frequency) direction costs more under CM than a smooth one of equal L2 size
    noise = ColoredNoise(16)
    t = torch.as_tensor(time_grid(16))
    smooth = torch.sin(np.pi * t)[None, :, None]
    rough = torch.cos(15 * np.pi * t)[None, :, None]
    smooth, rough = smooth / smooth.norm(), rough / rough.norm()
    z = torch.zeros_like(smooth)
    assert cameron_martin_loss(rough, z, noise) > 100 * cameron_martin_loss(smooth, z, noise)


def test_noise_law_builds_every_covariance_family_from_one_spec():
    """`noise.noise_law` is the one factory: each family of `COVARIANCES` from a `NoiseSpec`, the same law as the
    class built directly; an unknown family is refused by name."""
    from bkediff_minimal.noise import COVARIANCES, ColoredNoise, NoiseSpec, WhiteNoise, noise_law

    assert set(COVARIANCES) == {"white", "colored"}
    w = noise_law(NoiseSpec("white", 7))
    assert isinstance(w, WhiteNoise) and torch.equal(w.L, WhiteNoise(7).L)
    c = noise_law(NoiseSpec("colored", 9, length_scale=0.2, variance=2.0, nu=2.5), torch.float64)
    ref = ColoredNoise(9, length_scale=0.2, variance=2.0, nu=2.5, dtype=torch.float64)
    assert torch.equal(c.L, ref.L) and c.L.dtype == torch.float64
    with pytest.raises(ValueError, match="noise kind must be one of"):
        noise_law(NoiseSpec("pink", 4))
