"""Ground truth for the bottleneck: the throughput LP and its shadow prices (the paper's "LP dual (shadow prices)
identifies the bottleneck as the station with non-zero opportunity cost").

Flow formulation of a serial line: flows x_0 (releases) and x_k out of station k::

    maximize  x_n
    s.t.      x_k - x_{k-1} = 0             k = 1..n      (flow conservation: every job visits every station)
              x_k / mu_k     <= 1           k = 1..n      (utilization of station k at most 1)
              x_0            <= lambda                    (the market: no more releases than arrivals)
              x >= 0.

The optimum is x* = min(lambda, min_k mu_k). By LP duality the shadow price of the capacity row of station k is
the throughput gained per extra unit of that station's time, dx*/d(capacity_k) = mu_k where station k is the
unique binding minimum, and 0 elsewhere (a non-binding row has a zero dual, complementary slackness); the market
row's price is 1 when lambda is the binding minimum. HiGHS reports the duals (``res.ineqlin.marginals``, the
derivative of the *minimized* objective -x_n with respect to each right-hand side, hence the minus sign below).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog


@dataclass(frozen=True)
class ThroughputLP:
    throughput: float  # x*
    shadow_prices: np.ndarray  # (n,) dual of each station's capacity row, >= 0
    market_price: float  # dual of the arrival row
    bottleneck: int  # station with the largest shadow price; -1 when the market (lambda) binds

    @property
    def is_market_constrained(self) -> bool:
        return self.bottleneck < 0


def throughput_lp(service_rates, arrival_rate: float | None = None) -> ThroughputLP:
    """Solve the throughput LP with HiGHS and read the bottleneck from its shadow prices."""
    mu = np.asarray(service_rates, dtype=float)
    if mu.ndim != 1 or len(mu) == 0 or not np.all(np.isfinite(mu)) or not np.all(mu > 0):
        raise ValueError(f"service_rates={service_rates!r} must be a non-empty 1-D array of positive rates")
    if arrival_rate is not None and not arrival_rate > 0:
        raise ValueError(f"arrival_rate={arrival_rate!r} must be > 0 or None (no market row)")
    n = len(mu)
    c = np.zeros(n + 1)
    c[-1] = -1.0  # maximize x_n
    a_eq = np.zeros((n, n + 1))
    for k in range(1, n + 1):
        a_eq[k - 1, k], a_eq[k - 1, k - 1] = 1.0, -1.0
    a_ub = np.zeros((n + (arrival_rate is not None), n + 1))
    for k in range(1, n + 1):
        a_ub[k - 1, k] = 1.0 / mu[k - 1]
    b_ub = np.ones(len(a_ub))
    if arrival_rate is not None:
        a_ub[n, 0] = 1.0
        b_ub[n] = arrival_rate
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=np.zeros(n), bounds=[(0, None)] * (n + 1),
                  method="highs")
    if res.status != 0:
        raise RuntimeError(f"throughput LP failed: {res.message}")
    duals = -np.asarray(res.ineqlin.marginals)
    prices = np.clip(duals[:n], 0.0, None)
    market = float(max(duals[n], 0.0)) if arrival_rate is not None else 0.0
    bottleneck = int(np.argmax(prices)) if prices.max() > market else -1
    return ThroughputLP(throughput=float(-res.fun), shadow_prices=prices, market_price=market, bottleneck=bottleneck)
