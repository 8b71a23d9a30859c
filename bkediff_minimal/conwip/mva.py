"""Exact Mean Value Analysis of a closed serial line (Reiser and Lavenberg 1980).

A CONWIP line that is always at its cap N (``LineConfig(saturated=True)``) with exponential single servers
(``gamma_shape = 1``) is a closed product-form (Gordon-Newell) network: one class, N jobs, single-server FCFS
stations with service demands D_k = 1 / mu_k visited once per cycle. MVA gives its throughput without simulation,
by the arrival theorem (a job arriving at station k sees the network in equilibrium with N - 1 jobs):

    R_k(n) = D_k (1 + Q_k(n - 1)),   X(n) = n / sum_k R_k(n),   Q_k(n) = X(n) R_k(n),   Q_k(0) = 0.

It is the independent truth the simulator is checked against (tests/test_conwip_line.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MVAResult:
    throughput: float  # X(N), jobs per time step
    queue_lengths: np.ndarray  # Q_k(N): mean jobs at station k (waiting + in service)
    residence_times: np.ndarray  # R_k(N): mean time a job spends at station k per visit
    utilization: np.ndarray  # U_k = X D_k


def mva_closed_serial(service_rates, n_jobs: int) -> MVAResult:
    """Exact MVA for `n_jobs` jobs cycling through single exponential servers with rates `service_rates`."""
    mu = np.asarray(service_rates, dtype=float)
    if mu.ndim != 1 or len(mu) == 0 or not np.all(mu > 0):
        raise ValueError(f"service_rates={service_rates!r} must be a non-empty 1-D array of positive rates")
    if not (isinstance(n_jobs, (int, np.integer)) and n_jobs >= 1):
        raise ValueError(f"n_jobs={n_jobs!r} must be an integer >= 1")
    d = 1.0 / mu
    qlen = np.zeros_like(d)
    for n in range(1, n_jobs + 1):
        r = d * (1.0 + qlen)
        x = n / r.sum()
        qlen = x * r
    return MVAResult(throughput=float(x), queue_lengths=qlen, residence_times=r, utilization=x * d)
