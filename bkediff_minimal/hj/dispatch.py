"""The dispatch models of the paper's HJ experiment and the safety envelope on the (q_c, q_d) grid.

State x = (q_c, q_d): the queue at the bottleneck S2 and at the station after it, S3, on [0, 25]^2 (101 x 101
nodes, dx = 0.25). Failure: q_c > 20 (deadlock: the whole WIP cap piled at the bottleneck) or q_d < 1
(starvation of S3). The failure margin

    l(x) = min(q_c_max - q_c, q_d - q_d_min)                      (negative exactly inside the failure set)

is the signed distance to the failure set inside the safe region (in the corner q_c > 20, q_d < 1 it is not the
Euclidean distance, which does not matter: only the sign and the zero level set are certified). Two dynamics:

* **public example** (the example that accompanies the paper's HJ tool; docs/DESIGN.md, "Hamilton-Jacobi safety
  filter"): u = (u1, u2) in {0, 1}^2 gates the *services* of S2 and S3,  q_c' = lambda - u1 mu_c,
  q_d' = u1 mu_c - u2 mu_d, lambda = 1.0, mu_c = 0.715, mu_d = 1.3. This is the model whose controls match the
  line's dispatch interface.
* **paper's text**: f = (lambda_in - mu_2 1[q_c > 0], mu_2 1[q_c > 0] - mu_3 1[q_d > 0]) has *no* control,
  although the text says u in {0, 1} "controls whether to release a new job into the system". We resolve it
  as written in words: u gates the *release*, q_c' = u lambda_in - mu_2 1[q_c > 0]
  (``gate_release=False`` gives the literal, uncontrolled field).

Avoid formulation (Mitchell, Bayen and Tomlin 2005): the tube V(x, T) = max_u min_{s <= T} l(x(s)); the envelope
at horizon T is {V(., T) > 0}. Because lambda > mu_c, q_c grows at least at lambda - mu_c whatever the dispatch,
so in the public model every state reaches q_c > 20 eventually: the envelope shrinks with T, and the "safe
fraction" is a function of the horizon, not one number. Closed form (u = (1, 0) is optimal everywhere):
V(x, T) = min(q_c_max - q_c - (lambda - mu_c) T, q_d - q_d_min)  (`public_envelope_closed_form`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..errors import check_int, check_number, check_numbers
from ..experiments.config import ExperimentConfig
from .dynamics import FiniteControlDynamics
from .grid import Grid, uniform_grid
from .solver import Solution, solve

MAX_HORIZON = 1000.0  # time steps; the public model's envelope is empty after ~90 (q_c grows at lambda - mu_c)
MAX_NODES = 1001  # per axis (the paper: 101)


@dataclass(frozen=True)
class DispatchModel:
    """Rates and failure thresholds of the 2-D dispatch abstraction (defaults: the public example)."""

    arrival_rate: float = 1.0  # lambda (lambda_in)
    mu_c: float = 0.715  # S2, the bottleneck (mu_2 in the paper's text)
    mu_d: float = 1.3  # S3 (mu_3)
    qc_max: float = 20.0  # deadlock when q_c > qc_max
    qd_min: float = 1.0  # starvation when q_d < qd_min

    def __post_init__(self):
        for name in ("arrival_rate", "mu_c", "mu_d"):
            check_number(name, getattr(self, name), 0.0, lo_open=True)
        check_number("qc_max", self.qc_max)
        check_number("qd_min", self.qd_min)


def dispatch_grid(n: int = 101, q_max: float = 25.0) -> Grid:
    """The (q_c, q_d) grid on [0, q_max]^2 with n x n nodes, linear extrapolation at the edges."""
    return uniform_grid((0.0, 0.0), (q_max, q_max), (n, n), "extrapolate")


def failure_margin(grid: Grid, model: DispatchModel = DispatchModel()) -> np.ndarray:
    """l(x) = min(qc_max - q_c, q_d - qd_min): negative exactly in the failure set."""
    qc, qd = grid.states
    return np.minimum(model.qc_max - qc, qd - model.qd_min)


def public_dynamics(model: DispatchModel = DispatchModel()) -> FiniteControlDynamics:
    """q_c' = lambda - u1 mu_c, q_d' = u1 mu_c - u2 mu_d, u in {0, 1}^2; the control maximises (avoid)."""
    lam, mc, md = model.arrival_rate, model.mu_c, model.mu_d
    controls = np.array([[1, 1], [1, 0], [0, 1], [0, 0]], float)  # nominal (1, 1) first

    def f(x, u):
        one = np.ones_like(x[0])
        return np.stack([(lam - u[0] * mc) * one, (u[0] * mc - u[1] * md) * one])

    return FiniteControlDynamics(f, controls, "max", name="public example")


def paper_text_dynamics(model: DispatchModel = DispatchModel(), gate_release: bool = True) -> FiniteControlDynamics:
    """The paper's f with indicators; u in {0, 1} gates the release (or no control with gate_release=False)."""
    lam, m2, m3 = model.arrival_rate, model.mu_c, model.mu_d
    controls = np.array([[1.0], [0.0]]) if gate_release else np.array([[1.0]])

    def f(x, u):
        busy2 = (x[0] > 0).astype(float)
        busy3 = (x[1] > 0).astype(float)
        return np.stack([u[0] * lam - m2 * busy2, m2 * busy2 - m3 * busy3])

    return FiniteControlDynamics(f, controls, "max", name="paper text" + (" (u gates release)" if gate_release
                                                                           else " (no control)"))


def public_envelope_closed_form(grid: Grid, horizon: float, model: DispatchModel = DispatchModel()) -> np.ndarray:
    """Exact tube value of the public model: V = min(qc_max - q_c - (lambda - mu_c) T, q_d - qd_min).

    u = (1, 0) is optimal from every state: u1 = 1 slows the growth of q_c the most, u2 = 0 makes q_d
    non-decreasing, so min over time of l is attained at T (for q_c) and at 0 (for q_d). Valid while
    lambda >= mu_c (q_c cannot be made to decrease).
    """
    if model.arrival_rate < model.mu_c:
        raise ValueError("the closed form needs arrival_rate >= mu_c (q_c non-decreasing under every control)")
    qc, qd = grid.states
    return np.minimum(model.qc_max - qc - (model.arrival_rate - model.mu_c) * horizon, qd - model.qd_min)


def safe_fraction(values: np.ndarray) -> float:
    """Share of grid nodes with V > 0 (certified safe over the horizon)."""
    return float(np.mean(np.asarray(values) > 0))


def envelope(horizons, *, model: DispatchModel = DispatchModel(), dynamics: str = "public", n: int = 101,
             q_max: float = 25.0, order: int = 1, rk: int = 1, scheme: str = "upwind", cfl: float = 0.75) -> Solution:
    """The avoid tube V(., T) on the n x n (q_c, q_d) grid at each horizon T of `horizons` (in time steps).

    `dynamics`: ``"public"``, ``"paper"`` (u gates release) or ``"paper_uncontrolled"``. The default scheme is
    the monotone first-order upwind one (it keeps the comparison principle: more controls never shrink the set).
    """
    makers = {"public": lambda: public_dynamics(model),
              "paper": lambda: paper_text_dynamics(model, True),
              "paper_uncontrolled": lambda: paper_text_dynamics(model, False)}
    if dynamics not in makers:
        raise ValueError(f"dynamics={dynamics!r}; expected one of {sorted(makers)}")
    horizons = check_numbers("horizon", np.atleast_1d(np.asarray(horizons, float)).tolist(), 0.0, MAX_HORIZON)
    n = check_int("n", n, 3, MAX_NODES)
    q_max = check_number("q_max", q_max, 0.0, lo_open=True)
    grid = dispatch_grid(n, q_max)
    return solve(grid, makers[dynamics](), failure_margin(grid, model), horizons, tube=True, scheme=scheme,
                 order=order, rk=rk, cfl=cfl)


@dataclass(frozen=True)
class EnvelopeConfig(ExperimentConfig):
    """The safety-envelope experiment (M11): grid, horizons of the safe-fraction curve, solver settings."""

    n: int = 101
    q_max: float = 25.0
    horizon_max: float = 60.0  # time steps (the rates are per step)
    n_horizons: int = 61
    order: int = 1  # monotone first-order upwind: exact on this piecewise-linear problem away from its kink
    rk: int = 1
    timing_repeats: int = 3
    SIZES: ClassVar[dict] = {"ci": dict(n_horizons=13, timing_repeats=1), "book": {}, "paper": {}}

    def __post_init__(self):
        check_int("n", self.n, 3, MAX_NODES)
        check_number("q_max", self.q_max, 0.0, lo_open=True)
        check_number("horizon_max", self.horizon_max, 0.0, MAX_HORIZON)
        check_int("n_horizons", self.n_horizons, 1, 100_000)
        check_int("order", self.order, 1, 3)
        check_int("rk", self.rk, 1, 3)
        check_int("timing_repeats", self.timing_repeats, 1, 1000)

    def horizons(self) -> np.ndarray:
        return np.linspace(0.0, self.horizon_max, self.n_horizons)
