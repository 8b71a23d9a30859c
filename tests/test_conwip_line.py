"""The CONWIP line against queueing theory: MVA (closed exponential line), Little's law, the dispatch gate."""
import numpy as np
import pytest

from bkediff_minimal.conwip.line import LineConfig, simulate_line
from bkediff_minimal.conwip.mva import mva_closed_serial


def _batch_means(x, n_batches=20):
    b = np.asarray(x[: len(x) // n_batches * n_batches], float).reshape(n_batches, -1).mean(1)
    return b.mean(), b.std(ddof=1) / np.sqrt(n_batches)


def test_defaults_are_the_papers_line():
    cfg = LineConfig()
    mu = cfg.service_rates()
    assert cfg.n_stations == 6 and cfg.wip_cap == 20 and cfg.arrival_rate == 1.0
    np.testing.assert_allclose(mu, [1.3, 0.715, 1.3, 1.3, 1.3, 1.3])
    assert cfg.dispatch_stations == (1, 2)
    mu5 = LineConfig(bottleneck_index=4, other_rates=(1.0, 2.0, 3.0, 4.0, 5.0)).service_rates()
    np.testing.assert_allclose(mu5, [1.0, 2.0, 3.0, 4.0, 0.55, 5.0])


def test_mva_closed_forms():
    # one job: the cycle time is the sum of the mean service times
    assert mva_closed_serial([1.0, 2.0, 4.0], 1).throughput == pytest.approx(1 / (1 + 0.5 + 0.25))
    # two identical exponential stations, N jobs: X = mu N / (N + 1) (birth-death chain on the split of jobs)
    for n in (1, 3, 10):
        assert mva_closed_serial([2.0, 2.0], n).throughput == pytest.approx(2.0 * n / (n + 1))
    res = mva_closed_serial(LineConfig().service_rates(), 20)
    assert res.queue_lengths.sum() == pytest.approx(20)
    assert res.throughput < 0.715


def test_simulated_throughput_matches_mva_for_a_saturated_exponential_line():
    cfg = LineConfig(saturated=True, gamma_shape=1.0, warmup_steps=200)
    tr = simulate_line(cfg, n_steps=20_000, seed=3)
    mva = mva_closed_serial(cfg.service_rates(), cfg.wip_cap)
    x, se = _batch_means(tr.departures)
    assert abs(x - mva.throughput) < 4 * se + 1e-3, (x, se, mva.throughput)
    assert np.all(tr.wip == cfg.wip_cap)
    # mean queue lengths agree too (looser: queue series are strongly autocorrelated)
    np.testing.assert_allclose(tr.queues.mean(0), mva.queue_lengths, atol=0.6)
    np.testing.assert_allclose(tr.utilization, mva.utilization, atol=0.02)


def test_mva_check_can_fail_for_a_wrong_rate():
    # the same comparison against a line whose bottleneck is 10% faster than the simulated one fails
    cfg = LineConfig(saturated=True, gamma_shape=1.0, warmup_steps=200)
    tr = simulate_line(cfg, n_steps=20_000, seed=3)
    wrong = mva_closed_serial(cfg.replace(bottleneck_factor=0.605).service_rates(), cfg.wip_cap)
    x, se = _batch_means(tr.departures)
    assert abs(x - wrong.throughput) > 4 * se + 1e-3


@pytest.mark.parametrize("arrival_rate", [0.5, 1.0])
def test_littles_law(arrival_rate):
    cfg = LineConfig(arrival_rate=arrival_rate, warmup_steps=500)
    tr = simulate_line(cfg, n_steps=20_000, seed=1)
    j = tr.jobs
    t0, t1 = tr.times[0], tr.times[-1] + 1
    done = (j.release >= t0) & (j.exit < t1)
    lam = tr.throughput  # jobs per step through the line
    w_line = np.mean(j.exit[done] - j.release[done])
    assert tr.wip.mean() == pytest.approx(lam * w_line, rel=0.03)  # L = lambda W for the whole line
    # and station by station: jobs at station k = throughput x time spent there (from the per-job records)
    arrive_k = np.column_stack([j.release, j.finish[:, :-1]])
    w_k = np.mean(j.finish[done] - arrive_k[done], axis=0)
    np.testing.assert_allclose(tr.queues.mean(0), lam * w_k, rtol=0.06, atol=0.05)
    assert np.all(tr.wip <= cfg.wip_cap)
    if arrival_rate < 0.715:  # a stable line: throughput = arrival rate, nobody waits long outside
        assert lam == pytest.approx(arrival_rate, rel=0.03)
    else:  # overloaded: throughput capped by the bottleneck, WIP at the cap, the outside queue grows
        assert lam < 0.715 + 0.02 and tr.wip.mean() > 19 and tr.outside[-1] > tr.outside[0]


def test_dispatch_gate_holds_the_stations():
    cfg = LineConfig(arrival_rate=1.0)
    calls = []

    def hold_s2_after_50(t, q):
        calls.append((t, q.sum()))
        return (0, 1) if t >= 50 else (1, 1)

    tr = simulate_line(cfg, n_steps=100, seed=0, dispatch=hold_s2_after_50)
    assert len(calls) == 100 and calls[0][0] == 0.0
    assert np.all(tr.dispatch[50:, 0] == 0) and np.all(tr.dispatch[:50] == 1)
    starts = tr.jobs.start[:, 1]
    assert np.nanmax(starts) < 50.0 + 1e-9  # S2 starts nothing once held
    # S2's queue only grows while held, and S3 drains (nothing new reaches it after the running service)
    assert np.all(np.diff(tr.queues[52:, 1]) >= 0)
    assert tr.queues[-1, 2:].sum() == 0
    # holding S3 blocks S3's starts instead
    tr3 = simulate_line(cfg, n_steps=100, seed=0, dispatch=lambda t, q: (1, 0) if t >= 50 else (1, 1))
    assert np.nanmax(tr3.jobs.start[:, 2]) < 50.0 + 1e-9
    assert tr3.departures[60:].sum() == 0


def test_trace_shapes_and_conservation():
    cfg = LineConfig(warmup_steps=10)
    tr = simulate_line(cfg, n_steps=300, seed=2)
    assert tr.queues.shape == (300, 6) and tr.wip.shape == tr.outside.shape == tr.departures.shape == (300,)
    np.testing.assert_array_equal(tr.times, np.arange(10, 310))
    j = tr.jobs
    released = j.release <= tr.times[-1]
    # WIP at the last snapshot = released minus exited by then
    t = tr.times[-1]
    assert tr.wip[-1] == np.sum(j.release <= t) - np.sum(j.exit <= t)
    assert tr.outside[-1] == np.sum(j.arrival <= t) - np.sum(j.release <= t)
    rel = ~np.isnan(j.release)
    started = np.nan_to_num(j.start[rel], nan=np.inf)
    assert np.all(started >= j.release[rel, None] - 1e-12)
    assert np.all(np.isnan(j.start[~rel]))  # outside jobs have started nothing
    assert released.any()
    # same seed, same run
    np.testing.assert_array_equal(simulate_line(cfg, 300, 2).queues, tr.queues)


@pytest.mark.parametrize("kwargs,word", [(dict(n_stations=0), "n_stations"), (dict(wip_cap=0), "wip_cap"),
                                         (dict(arrival_rate=0.0), "arrival_rate"),
                                         (dict(bottleneck_index=6), "bottleneck_index"),
                                         (dict(gamma_shape=-1.0), "gamma_shape"),
                                         (dict(other_rates=(1.0,)), "other_rates")])
def test_bad_config_raises(kwargs, word):
    with pytest.raises(ValueError, match=word):
        LineConfig(**kwargs)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="n_steps"):
        simulate_line(LineConfig(), 0, 0)
    with pytest.raises(ValueError, match="bottleneck_index"):
        simulate_line(LineConfig(bottleneck_index=5), 10, 0, dispatch=lambda t, q: (1, 1))
    with pytest.raises(ValueError, match="dispatch returned"):
        simulate_line(LineConfig(), 10, 0, dispatch=lambda t, q: (2, 1))
    with pytest.raises(ValueError, match="service_rates"):
        mva_closed_serial([1.0, -1.0], 3)


def test_littles_law_helper_agrees_with_itself_and_the_cap():
    from bkediff_minimal.conwip.queueing import littles_law

    tr = simulate_line(LineConfig(warmup_steps=300), n_steps=10_000, seed=4)
    ll = littles_law(tr)
    assert ll["L"].shape == ll["W"].shape == (7,)
    np.testing.assert_allclose(ll["L"], ll["lambda_W"], rtol=0.06, atol=0.05)
    assert ll["L"][0] == pytest.approx(ll["L"][1:].sum())  # the line's WIP is the sum of the stations'
