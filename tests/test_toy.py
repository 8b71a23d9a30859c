"""The toy experiment of chapters 04-05: data, sample statistics, the training loop and the cached runner."""
import numpy as np
import pytest
import torch

from bkediff_minimal import spectra, toy
from bkediff_minimal.diffusion import NoiseSchedule
from bkediff_minimal.nets import ConditionalUnet1D
from bkediff_minimal.noise import ColoredNoise
from bkediff_minimal.training import train_denoiser


def test_sinusoid_curves():
    x = toy.sinusoid_curves(50, 16, 2, seed=1)
    assert x.shape == (50, 16, 2) and x.abs().max() <= 1.0
    assert torch.equal(x, toy.sinusoid_curves(50, 16, 2, seed=1))
    with pytest.raises(ValueError, match="t_p"):
        toy.sinusoid_curves(5, 1)


def test_roughness_and_cm_norm_against_closed_forms():
    t = np.linspace(0, 1, 33)
    x = (t**2)[None, :, None]  # int_0^1 |x''|^2 = 4
    assert toy.roughness(x) == pytest.approx(4 * 31 / 32, rel=1e-9)
    nz = ColoredNoise(16)
    h = np.random.default_rng(0).normal(size=(3, 16, 1))
    want = [spectra.cameron_martin_norm_sq_gram(h[i, :, 0], nz.cov.numpy()) for i in range(3)]
    np.testing.assert_allclose(toy.cm_norm_sq(h, nz), want, rtol=1e-8)
    e = toy.mode_energy(h, nz)
    assert e.shape == (16,) and np.isclose(e.sum(), (h**2).sum() / 3)


def test_train_denoiser_reduces_the_loss():
    torch.manual_seed(0)
    data = toy.sinusoid_curves(256, 8, 1, seed=0)
    net = ConditionalUnet1D(1, 0, 16, (16, 32))
    hist = train_denoiser(net, data, ColoredNoise(8), NoiseSchedule(), loss="cm", steps=120, batch_size=32, lr=3e-3)
    assert np.mean(hist[-20:]) < 0.8 * np.mean(hist[:20])
    with pytest.raises(ValueError, match="data"):
        train_denoiser(net, data[:, :4], ColoredNoise(8), NoiseSchedule())


def test_run_toy_is_cached():
    cfg = toy.ToyDiffusionConfig.for_profile("ci", steps=3, n_train=32, n_samples=4)
    r1 = toy.run_toy(cfg)
    assert r1["samples/colored+CM"].shape == (4, 16, 2)
    assert set(toy.ARMS) <= {k.split("/", 1)[1] for k in r1 if k.startswith("loss/")}
    r2 = toy.run_toy(cfg)
    assert r2["_meta"]["key"] == r1["_meta"]["key"] and r2["_meta"]["wall_s"] == r1["_meta"]["wall_s"]
    model = toy.load_arm(r2, "white+MSE", cfg)
    assert isinstance(model, ConditionalUnet1D)
