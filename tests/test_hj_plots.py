"""Chapter 23's figures and tables (bkediff_minimal.hj.plots) on a short real filter experiment and real envelopes."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bkediff_minimal.claims import composite as benchmark  # noqa: E402
from bkediff_minimal.hj import (  # noqa: E402
    dispatch_grid,
    envelope,
    plots,
    public_envelope_closed_form,
    uniform_grid,
)
from bkediff_minimal.hj.line_filter import FilterConfig, filter_experiment  # noqa: E402


@pytest.fixture(scope="module")
def res():
    cfg = FilterConfig(n_runs=2, n_steps=120, fp_samples_per_run=1, sweep_horizons=(4.0, 16.0), sweep_margins=(0.5,),
                       sweep_runs=1)
    return cfg, filter_experiment(cfg)


def test_filter_totals_and_sweep_table_follow_the_experiment(res):
    cfg, r = res
    t = plots.filter_totals(r)
    assert list(t.columns) == ["uncontrolled", "HJ filtered"]
    assert t.loc["overrides", "uncontrolled"] == f"{r['totals']['uncontrolled']['overrides']:,}"
    assert t.loc["steps", "HJ filtered"] == f"{r['totals']['filtered']['steps']:,}"
    sw = plots.sweep_table(r["sweep"])
    assert len(sw) == len(cfg.sweep_horizons) * len(cfg.sweep_margins)
    row = r["sweep"][0]
    expect = 100 * (1 - row["deadlock_filtered"] / max(row["deadlock_uncontrolled"], 1))
    assert sw["deadlock reduction %"].iloc[0] == pytest.approx(expect)
    assert set(plots.SWEEP_COLUMNS) <= set(sw.columns)
    figs = [plots.per_run_histograms(r), plots.sweep_figure(sw, cfg.sweep_margins)]
    assert [len(f.axes) for f in figs] == [2, 3]
    plt.close("all")


def test_envelope_frames_and_traces(res):
    cfg, r = res
    grid = dispatch_grid(101, 25.0)
    v = envelope([cfg.horizon]).values[-1]
    v_exact, levels = public_envelope_closed_form(grid, cfg.horizon), {0.0: envelope([0.0]).values[-1]}
    fig = plots.envelope_figure(grid, v, v_exact, levels, {"public": [0.7, 0.6]}, [0.0, 16.0], {}, cfg.horizon)
    assert len(fig.axes) == 3  # two panels and the colour bar
    held = r["trace_dispatch_filtered"][:, 1] == 0
    fr = plots.filter_frames(grid, v, cfg.margin, r["trace_queues_filtered"], held, n_show=100, n_frames=2)
    tr = plots.filter_traces(r["trace_queues_uncontrolled"], r["trace_queues_filtered"], held, n_show=100)
    assert len(fr.axes) == 2 and len(tr.axes) == 2
    plt.close("all")


def test_solver_and_composite_figures():
    x = uniform_grid(-1, 1, 11).axes[0]
    errs = {"a": [0.1, 0.05]}
    fig = plots.solver_checks(x, [x], [x], (0.5,), x, errs, {"a": np.array([1.0])}, [10, 20])
    assert len(fig.axes) == 2
    scores = {k: benchmark.composite_score(0.2, 0.8, 0.1, None) for k in ("InfDiff+HJ", "LSTM+CONWIP")}
    fig = plots.composite_figure(scores, benchmark.PAPER_TABLE, benchmark.WEIGHTS, benchmark.composite_terms)
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()][1] == "InfDiff+HJ\nmeasured"
    plt.close("all")
