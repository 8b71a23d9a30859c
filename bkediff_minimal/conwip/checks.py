"""Checks of the simulated line against exact results (chapter 20): batch-means errors and MVA."""
from __future__ import annotations

import numpy as np

from .line import LineConfig, simulate_line
from .mva import mva_closed_serial


def batch_means(x, n_batches: int = 20) -> tuple[float, float]:
    """Mean of a stationary series and its batch-means standard error (`n_batches` equal batches)."""
    if n_batches < 2 or len(x) < n_batches:
        raise ValueError(f"need at least 2 batches of one value (n_batches = {n_batches}, len(x) = {len(x)})")
    b = np.asarray(x[: len(x) // n_batches * n_batches], float).reshape(n_batches, -1).mean(1)
    return float(b.mean()), float(b.std(ddof=1) / np.sqrt(n_batches))


def mva_rows(caps, n_steps: int, warmup_steps: int, seed: int, shapes=(1.0, 2.0), **line_kw) -> np.ndarray:
    """Simulate the saturated line at every WIP level of `caps` and Gamma shape of `shapes`; rows
    (shape, N, simulated throughput, batch-means s.e., MVA throughput of the exponential line)."""
    rows = []
    for shape in shapes:
        for n in caps:
            lc = LineConfig(wip_cap=n, saturated=True, gamma_shape=shape, warmup_steps=warmup_steps, **line_kw)
            x, se = batch_means(simulate_line(lc, n_steps, seed=seed + n).departures)
            rows.append((shape, n, x, se, mva_closed_serial(lc.service_rates(), n).throughput))
    return np.array(rows)
