"""The bottleneck detector: the per-station residual vanishes for the exact denoiser and localizes an error;
the detection metrics on hand-made scores."""
import numpy as np
import pytest
import torch

from bkediff_minimal.conwip.bottleneck import detection_metrics, station_residual
from bkediff_minimal.diffusion import GaussianDenoiser
from bkediff_minimal.kernels import matern_gram, time_grid
from bkediff_minimal.noise import ColoredNoise

D = 3  # stations (small, so the exact trace is cheap)


def _setup():
    noise = ColoredNoise(16, length_scale=0.25, variance=2.0, dtype=torch.float64)
    data_K = matern_gram(time_grid(16), nu=1.5, length_scale=0.5, variance=1.0)
    sigma = np.kron(data_K, np.diag([0.5, 1.0, 2.0]))  # Gaussian "queue" data with one variance per station
    den = GaussianDenoiser(sigma, noise, d=D)
    g = torch.Generator().manual_seed(0)
    x = noise.sample((2, 16, D), generator=g)
    return noise, den, x, g


def test_exact_denoiser_has_zero_station_residual():
    noise, den, x, g = _setup()
    r = station_residual(den.eps_s, x, torch.full((2,), 0.4, dtype=torch.float64), noise, probes=0)
    assert r.shape == (2, D)
    assert float(r.max()) < 1e-6


def test_an_error_at_one_station_is_localized_there():
    noise, den, x, g = _setup()
    mask = torch.zeros(1, 1, D, dtype=torch.float64)
    mask[..., 2] = 1.0

    def wrong_at_station_2(y, s):  # the exact denoiser plus a smooth non-linear error on station 3 only
        return den.eps_s(y, s) + 0.3 * torch.tanh(y) * mask

    r = station_residual(wrong_at_station_2, x, torch.full((2,), 0.4, dtype=torch.float64), noise, probes=0)
    assert torch.all(r.argmax(-1) == 2)
    assert float(r[:, 2].min()) > 1e-2 and float(r[:, :2].max()) < 1e-6
    # the Hutchinson estimate of the trace ranks the same station first
    rh = station_residual(wrong_at_station_2, x, torch.full((2,), 0.4, dtype=torch.float64), noise, probes=8,
                          generator=g)
    assert torch.all(rh.argmax(-1) == 2)


def test_detection_metrics():
    truth = np.array([1, 1, 1, 1])
    scores = np.array([[0.1, 5.0, 0.1, 0.1], [0.1, 5.0, 3.0, 0.1], [1.0, 1.1, 1.0, 1.0], [4.0, 1.0, 1.0, 1.0]])
    m = detection_metrics(scores, truth, flag_ratio=2.0)
    assert m["p_at_1"] == pytest.approx(3 / 4)
    # flags: run 0 {1}; run 1 {1} (5 >= 2 x mean(0.1, 3, 0.1) = 2.13, but 3 < 2 x 1.73); run 2 none; run 3 {0}
    tp, fp, fn = 2, 1, 2
    prec, rec = tp / (tp + fp), tp / (tp + fn)
    assert m["precision"] == pytest.approx(prec) and m["recall"] == pytest.approx(rec)
    assert m["f1"] == pytest.approx(2 * prec * rec / (prec + rec))
    assert m["snr"] == pytest.approx(scores[:, 1].mean() / np.delete(scores, 1, axis=1).mean())
