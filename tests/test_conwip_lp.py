"""The throughput LP's shadow prices name the slowest station (against the analytic dual)."""
import numpy as np
import pytest

from bkediff_minimal.conwip.lp import throughput_lp


def test_papers_line():
    res = throughput_lp([1.3, 0.715, 1.3, 1.3, 1.3, 1.3], arrival_rate=1.0)
    assert res.bottleneck == 1 and res.throughput == pytest.approx(0.715)
    np.testing.assert_allclose(res.shadow_prices, [0, 0.715, 0, 0, 0, 0], atol=1e-9)


@pytest.mark.parametrize("seed", range(20))
def test_bottleneck_is_the_slowest_station_for_random_rates(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 9))
    mu = rng.uniform(0.2, 3.0, n)
    res = throughput_lp(mu, arrival_rate=10.0)
    k = int(np.argmin(mu))
    assert res.bottleneck == k
    assert res.throughput == pytest.approx(mu.min())
    # analytic duals: d x*/d capacity_k = mu_k at the binding station, 0 elsewhere (complementary slackness)
    expected = np.zeros(n)
    expected[k] = mu[k]
    np.testing.assert_allclose(res.shadow_prices, expected, atol=1e-8)
    # the dual objective equals the primal one (strong duality)
    assert res.shadow_prices.sum() + 10.0 * res.market_price == pytest.approx(res.throughput)


def test_market_constrained_line_has_no_station_bottleneck():
    res = throughput_lp([1.0, 2.0, 3.0], arrival_rate=0.5)
    assert res.bottleneck == -1 and res.is_market_constrained
    assert res.market_price == pytest.approx(1.0) and np.allclose(res.shadow_prices, 0)


def test_bad_input():
    with pytest.raises(ValueError, match="service_rates"):
        throughput_lp([1.0, 0.0])
    with pytest.raises(ValueError, match="arrival_rate"):
        throughput_lp([1.0], arrival_rate=-1)
