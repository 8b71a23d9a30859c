"""The recorded WIP forecasters (results/conwip_forecasters): 100-step DDPM sampling of every recorded diffusion
forecaster stays finite and inside the queues' physical range [0, WIP cap]; the x0 clipping that keeps it there;
the xi-parameterized arm; the sweep's code path (ci size)."""
import json

import numpy as np
import pytest
import torch

from bkediff_minimal.conwip.configs import ForecastConfig
from bkediff_minimal.conwip.forecast_eval import ClippedX0, sample_paths, x0_range
from bkediff_minimal.conwip.forecast_sweep import EXPERIMENT, load_run_model, read_record
from bkediff_minimal.conwip.forecasters import ARMS, WhiteOutput, forecast_noise, make_infdiff, make_splits
from bkediff_minimal.diffusion import NoiseSchedule, predict_x0
from bkediff_minimal.paths import repo_root

RECORD = repo_root() / "results" / EXPERIMENT


@pytest.fixture(scope="module")
def book_splits():
    cfg = ForecastConfig.for_profile("book")
    return cfg, make_splits(cfg)[0]


@pytest.mark.skipif(not (RECORD / "summary.json").exists(), reason="no recorded forecasters")
def test_recorded_forecasters_sample_finite_and_in_range_with_ddpm(book_splits):
    cfg, splits = book_splits
    rec = read_record(RECORD.parent)
    cap = cfg.line_config().wip_cap
    past = torch.tensor(splits.normalize(splits.test.past[:12]), dtype=torch.float32)
    clip = x0_range(splits, cap)
    for arm in ARMS:
        model = load_run_model(cfg, rec["chosen"][arm], RECORD / "weights" / f"{arm}.pt")
        z = sample_paths(model, past, cfg, n_samples=4, seed=11, sampler="ddpm", clip=clip)
        jobs = splits.denormalize(z.numpy())
        assert np.isfinite(jobs).all(), arm
        assert jobs.min() >= -1e-3 and jobs.max() <= cap + 1e-3, (arm, jobs.min(), jobs.max())
        # the recorded check agrees: finite and nothing outside the range
        assert rec["ddpm"][arm]["clipped"]["finite"] and rec["ddpm"][arm]["clipped"]["outside"] == 0.0
    # the record's provenance names the command that made it
    prov = json.loads((RECORD / "provenance.json").read_text())
    assert prov["experiment"] == EXPERIMENT and prov["wall_s"] > 0


def test_clipped_x0_keeps_the_estimate_in_the_box():
    schedule = NoiseSchedule(100)
    lo, hi = torch.tensor([-1.0, 0.0]), torch.tensor([2.0, 0.5])

    def wild(x, t, cond=None):  # a noise predictor with a huge error
        return x + 50.0

    m = ClippedX0(wild, schedule, lo, hi)
    x = torch.randn(8, 16, 2, generator=torch.Generator().manual_seed(0))
    for step in (0, 50, 99):
        t = torch.full((8,), step)
        x0 = predict_x0(x, m(x, t), t, schedule)
        assert (x0 >= lo - 1e-3).all() and (x0 <= hi + 1e-3).all()
    # inside the box it changes nothing
    inside = lambda x, t, cond=None: torch.zeros_like(x)  # noqa: E731  (x0_hat = x / sqrt(abar) at x = 0: 0)
    t = torch.full((8,), 10)
    torch.testing.assert_close(ClippedX0(inside, schedule, lo, hi)(torch.zeros(8, 16, 2), t), torch.zeros(8, 16, 2))


def test_xi_parameterization_colors_the_output():
    cfg = ForecastConfig.for_profile("ci")
    noise = forecast_noise(cfg)
    torch.manual_seed(0)
    m = make_infdiff(cfg, prediction="xi")
    assert isinstance(m, WhiteOutput)
    x, t, c = torch.randn(3, 16, 6), torch.tensor([0, 5, 99]), torch.randn(3, 48)
    torch.testing.assert_close(m(x, t, c), noise.color(m.net(x, t, c)))
    with pytest.raises(ValueError, match="prediction"):
        make_infdiff(cfg, prediction="x0")
