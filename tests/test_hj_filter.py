"""The least-restrictive filter's decisions, the line events, and a short filtered line run."""
import numpy as np
import pytest

from bkediff_minimal.conwip.line import LineConfig
from bkediff_minimal.hj.dispatch import dispatch_grid, public_dynamics, public_envelope_closed_form
from bkediff_minimal.hj.filter import SafetyFilter
from bkediff_minimal.hj.line_filter import FilterConfig, evaluate_filter, false_positive_checks, line_events, run_pair


def _filter(margin=0.5, T=16.0):
    g = dispatch_grid()
    return SafetyFilter(g, public_envelope_closed_form(g, T), public_dynamics(), margin=margin)


def test_filter_keeps_nominal_inside_and_overrides_near_starvation():
    f = _filter()
    u, over = f((5.0, 10.0), (1, 1))
    assert tuple(u) == (1, 1) and not over
    # near starvation grad V = (0, 1): the best mode keeps S2 serving and holds S3, u = (1, 0)
    u, over = f((5.0, 1.0), (1, 1))
    assert tuple(u) == (1, 0) and over
    # near deadlock grad V = (-1, 0): u1 = 1 is optimal, u2 is a tie, so the nominal decision stands
    u, over = f((18.0, 10.0), (1, 1))
    assert f.value((18.0, 10.0)) < 0 and tuple(u) == (1, 1) and not over
    # a nominal decision that holds S2 near deadlock is overridden
    u, over = f((18.0, 10.0), (0, 1))
    assert tuple(u) == (1, 1) and over


def test_filter_bad_input():
    g = dispatch_grid()
    with pytest.raises(ValueError, match="margin"):
        SafetyFilter(g, np.zeros(g.shape), public_dynamics(), margin=-1)
    with pytest.raises(ValueError, match="shape"):
        SafetyFilter(g, np.zeros((5, 5)), public_dynamics())
    with pytest.raises(ValueError, match="not one of the controls"):
        _filter()((1.0, 1.0), (2, 1))


def test_line_events_definitions():
    q = np.zeros((5, 6), int)
    q[:, 1] = [20, 20, 3, 20, 0]
    q[:, 2] = [0, 2, 0, 1, 5]
    d = np.array([[1, 1], [1, 0], [1, 0], [1, 1], [1, 0]])
    ev = line_events(q, d, wip_cap=20)
    np.testing.assert_array_equal(ev["deadlock"], [1, 1, 0, 1, 0])
    np.testing.assert_array_equal(ev["deadlock_entry"], [1, 0, 0, 1, 0])
    np.testing.assert_array_equal(ev["starvation"], [1, 0, 1, 0, 0])
    np.testing.assert_array_equal(ev["s3_held"], [0, 1, 0, 0, 1])


def test_short_line_runs_filter_is_certified_and_fp_check_runs():
    f = _filter()
    line = LineConfig(warmup_steps=20)
    pair = run_pair(f, line, 150, seed=3)
    fs, us = pair["filtered"]["stats"], pair["uncontrolled"]["stats"]
    assert fs["unsafe"] == 0  # every decision at a state below the margin is a certified one
    assert us["overrides"] == 0 and fs["overrides"] > 0
    assert np.all(pair["uncontrolled"]["dispatch"] == 1)
    # the filter only ever holds S3 here (u1 = 1 is optimal everywhere in the public model)
    assert np.all(pair["filtered"]["dispatch"][:, 0] == 1)
    fps = false_positive_checks(f, line, 150, 3, pair["filtered"]["dispatch"], 2, 8, np.random.default_rng(0))
    assert len(fps) == 2 and all(isinstance(x["false_positive"], bool) for x in fps)


def test_evaluate_filter_summary_ci():
    cfg = FilterConfig.for_profile("ci")
    r = evaluate_filter(cfg, n_runs=2)
    assert r["n_runs"] == 2 and r["unsafe_share"]["filtered"] == 0.0
    assert 0 <= r["outside_share"]["uncontrolled"] <= 1
    assert r["deadlock_prevented"] == r["totals"]["uncontrolled"]["deadlock"] - r["totals"]["filtered"]["deadlock"]


def test_shared_uncontrolled_runs_give_the_same_result():
    f, g = _filter(margin=0.5), _filter(margin=1.5, T=4.0)
    line = LineConfig(warmup_steps=10)
    cache = {}
    a = run_pair(f, line, 120, 5, cache)
    b = run_pair(g, line, 120, 5, cache)  # uncontrolled run taken from the cache
    fresh = run_pair(g, line, 120, 5)
    assert len(cache) == 1
    assert b["uncontrolled"]["stats"] == fresh["uncontrolled"]["stats"]
    assert b["filtered"]["stats"] == fresh["filtered"]["stats"]
    np.testing.assert_array_equal(a["uncontrolled"]["queues"], fresh["uncontrolled"]["queues"])
