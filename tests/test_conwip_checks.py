"""Chapter 20's checks and figures: batch means, the MVA comparison rows, the line's figures."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bkediff_minimal.conwip import plots  # noqa: E402
from bkediff_minimal.conwip.checks import batch_means, mva_rows  # noqa: E402
from bkediff_minimal.conwip.line import LineConfig, simulate_line  # noqa: E402
from bkediff_minimal.conwip.mva import mva_closed_serial  # noqa: E402


def test_batch_means_mean_and_error():
    x = np.repeat(np.arange(4.0), 5)  # four batches of 5 with means 0, 1, 2, 3
    m, se = batch_means(x, n_batches=4)
    assert m == pytest.approx(1.5) and se == pytest.approx(np.std([0, 1, 2, 3], ddof=1) / 2)
    with pytest.raises(ValueError):
        batch_means(x, n_batches=1)


def test_mva_rows_match_mva_for_exponential_service():
    rows = mva_rows((2, 5), n_steps=3000, warmup_steps=50, seed=3, shapes=(1.0,))
    assert rows.shape == (2, 5) and list(rows[:, 1]) == [2, 5]
    rates = LineConfig(wip_cap=5).service_rates()
    assert rows[1, 4] == pytest.approx(mva_closed_serial(rates, 5).throughput)
    assert np.all(np.abs(rows[:, 2] - rows[:, 4]) < 5 * rows[:, 3])


def test_line_figures():
    line = LineConfig(warmup_steps=20)
    tr = simulate_line(line, 200, seed=0)
    figs = [plots.line_dynamics(tr, line, first=50),
            plots.mva_comparison(mva_rows((2, 3), 500, 20, 0, shapes=(1.0, 2.0)), line.service_rates(), (2, 3)),
            plots.shadow_prices(np.array([0, 1.3, 0, 0, 0, 0]))]
    assert [len(f.axes) for f in figs] == [4, 1, 1]
    assert len(figs[0].axes[0].lines) == line.n_stations
    plt.close("all")


def test_detector_figures_on_scores_with_a_known_bottleneck():
    rng = np.random.default_rng(0)
    n_runs, n_st = 8, 6
    truth = np.full(n_runs, 1)
    scores = rng.uniform(size=(n_runs, n_st))
    scores[:, 1] += 1.0
    study = {"main_truth": truth, "main_residual": scores, "main_mean_queue": scores,
             "main_metrics": {"residual": {"p_at_1": 1.0}, "mean_queue": {"p_at_1": 1.0}}}
    pos = np.repeat(np.arange(n_st), 2)
    for norm in ("train", "run"):
        study[f"pos_{norm}_residual"] = rng.uniform(size=(len(pos), n_st)) + np.eye(n_st)[pos]
        study[f"pos_{norm}_position"] = pos
    pm = {norm: {d: [{"p_at_1": 1.0}] * n_st for d in ("residual", "mean_queue")} for norm in ("train", "run")}
    figs = [plots.detector_scores(study, ("residual", "mean_queue"), {"residual": "R"}),
            plots.position_precision(pm, ("residual", "mean_queue"), {}), plots.position_heatmaps(study)]
    assert [len(f.axes) for f in figs] == [2, 2, 3]
    assert "S2 is the bottleneck" in figs[0]._suptitle.get_text()
    # the heat map's rows are scaled to their maximum: the diagonal (true position) is 1 here
    img = figs[2].axes[0].images[0].get_array()
    np.testing.assert_allclose(np.diag(img), 1.0)
    plt.close("all")
