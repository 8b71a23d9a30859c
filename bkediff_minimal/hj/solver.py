"""The level-set solver: monotone upwind and Lax-Friedrichs schemes, ENO2 derivatives, TVD Runge-Kutta.

We solve in *time-to-go* tau = -t >= 0 (the horizon), starting from the terminal condition V(x, 0) = l(x):

    set  :  d_tau V = H(x, grad V)                 the backward reachable *set* at exactly tau
    tube :  d_tau V = min(0, H(x, grad V))         the backward reachable *tube* over [0, tau]

(Mitchell, Bayen and Tomlin 2005: the backward-time form D_t V + min(0, H) = 0, V(x, 0) = l(x), with t from 0 to
-tau.) With H = max_u p . f (avoid) the tube's value is V(x, tau) = max_u min_{s <= tau} l(x(s)), so
{V(., tau) > 0} is the set of states from which some control keeps l > 0 for a time tau; with H = min_u p . f
(reach) {V <= 0} is the set from which the target {l <= 0} can be reached within tau.

Spatial schemes (Osher and Fedkiw 2003, ch. 5; Osher and Shu 1991):

* ``"upwind"``: every candidate p . f(x, u_j) is linear in p, so its exact Godunov flux is the upwind difference,
  sum_i max(f_i, 0) D_i^+ V + min(f_i, 0) D_i^- V; the numerical Hamiltonian is the max (or min) over the
  candidates. A max/min of monotone fluxes is monotone, hence convergent to the viscosity solution.
* ``"lax_friedrichs"``: H at the central derivative plus the dissipation sum_i alpha_i (D_i^+ - D_i^-) / 2,
  ``alpha_i = max |f_i|`` (global LF; monotone under the CFL condition, more diffusive than upwind).

``order=1`` uses one-sided differences D^+-; ``order=2`` the ENO2 corrections (the smaller in magnitude of two
second differences, `minmod`), second-order accurate where V is smooth. Time stepping: TVD Runge-Kutta of order
`rk` in {1, 2, 3} (Shu and Osher 1988), with the CFL-limited step ``dt = cfl / max_x sum_i max_u |f_i| / dx_i``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .dynamics import FiniteControlDynamics
from .grid import Grid

SCHEMES = ("upwind", "lax_friedrichs")


def _minmod(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.where(a * b > 0, np.where(np.abs(a) < np.abs(b), a, b), 0.0)


def one_sided_derivatives(grid: Grid, values: np.ndarray, order: int = 1) -> tuple[list, list]:
    """Left and right derivatives (D^- V, D^+ V) along every axis; ENO2-corrected when ``order == 2``."""
    if order not in (1, 2):
        raise ValueError(f"order={order!r}; expected 1 (first-order upwind) or 2 (ENO2)")
    minus, plus = [], []
    for a, dx in enumerate(grid.spacing):
        w = order  # ghost width
        p = grid.pad(values, a, w)
        n = values.shape[a]
        def sl(k, p=p, a=a, w=w, n=n):  # V_{i+k} as a view
            idx = [slice(None)] * p.ndim
            idx[a] = slice(w + k, w + k + n)
            return p[tuple(idx)]
        d_minus = (sl(0) - sl(-1)) / dx
        d_plus = (sl(1) - sl(0)) / dx
        if order == 2:
            c_prev = (sl(0) - 2 * sl(-1) + sl(-2)) / dx**2  # second difference at i-1
            c_here = (sl(1) - 2 * sl(0) + sl(-1)) / dx**2
            c_next = (sl(2) - 2 * sl(1) + sl(0)) / dx**2
            d_minus = d_minus + 0.5 * dx * _minmod(c_prev, c_here)
            d_plus = d_plus - 0.5 * dx * _minmod(c_here, c_next)
        minus.append(d_minus)
        plus.append(d_plus)
    return minus, plus


class _Discretisation:
    """The numerical Hamiltonian of one (grid, dynamics, scheme), with the velocity tables computed once."""

    def __init__(self, grid: Grid, dynamics: FiniteControlDynamics, scheme: str, order: int):
        if scheme not in SCHEMES:
            raise ValueError(f"scheme={scheme!r}; expected one of {SCHEMES}")
        self.grid, self.dynamics, self.scheme, self.order = grid, dynamics, scheme, order
        v = dynamics.velocities(grid)  # (m, d, *shape)
        self.v = v
        self.v_plus, self.v_minus = np.maximum(v, 0.0), np.minimum(v, 0.0)
        self.alpha = np.abs(v).reshape(v.shape[0], v.shape[1], -1).max(axis=(0, 2))  # (d,)
        if scheme == "upwind":
            self.rate = dynamics.max_speed(v, grid.spacing)
        else:
            self.rate = float(sum(a / dx for a, dx in zip(self.alpha, grid.spacing)))
        self.opt = np.max if dynamics.control_mode == "max" else np.min

    def hamiltonian(self, values: np.ndarray) -> np.ndarray:
        dm, dp = one_sided_derivatives(self.grid, values, self.order)
        dm, dp = np.stack(dm), np.stack(dp)  # (d, *shape)
        if self.scheme == "upwind":
            cand = (self.v_plus * dp[None] + self.v_minus * dm[None]).sum(1)  # (m, *shape)
            return self.opt(cand, axis=0)
        centre = 0.5 * (dp + dm)
        cand = (self.v * centre[None]).sum(1)
        diss = sum(a * 0.5 * (dp[i] - dm[i]) for i, a in enumerate(self.alpha))
        return self.opt(cand, axis=0) + diss


@dataclass
class Solution:
    """Values on the grid at each requested horizon: ``values[k]`` is V(., times[k])."""

    grid: Grid
    dynamics: FiniteControlDynamics
    times: np.ndarray
    values: np.ndarray
    n_steps: int
    dt: float
    wall_s: float
    settings: dict


def solve(grid: Grid, dynamics: FiniteControlDynamics, initial_values: np.ndarray, times, *,
          tube: bool = True, scheme: str = "upwind", order: int = 1, rk: int = 1,
          cfl: float = 0.75) -> Solution:
    """Integrate the level-set equation (module docstring) from V(., 0) = `initial_values` to each of `times`.

    `times` are horizons tau >= 0 in increasing order (0 allowed). ``tube=True`` solves the tube
    (min with zero), ``tube=False`` the set. Returns a `Solution` holding V at every requested time.
    """
    v0 = np.asarray(initial_values, float)
    if v0.shape != grid.shape:
        raise ValueError(f"initial_values has shape {v0.shape}; the grid has shape {grid.shape}")
    times = np.atleast_1d(np.asarray(times, float))
    if times.ndim != 1 or np.any(times < 0) or np.any(np.diff(times) < 0):
        raise ValueError(f"times={times!r} must be a 1-D increasing sequence of horizons >= 0")
    if rk not in (1, 2, 3):
        raise ValueError(f"rk={rk!r}; expected 1, 2 or 3 (TVD Runge-Kutta order)")
    if not 0 < cfl <= 1:
        raise ValueError(f"cfl={cfl!r} must be in (0, 1]")
    t0 = time.perf_counter()
    disc = _Discretisation(grid, dynamics, scheme, order)
    dt_max = cfl / disc.rate if disc.rate > 0 else np.inf

    def rhs(v):
        h = disc.hamiltonian(v)
        return np.minimum(h, 0.0) if tube else h

    def step(v, dt):
        if rk == 1:
            return v + dt * rhs(v)
        v1 = v + dt * rhs(v)
        if rk == 2:
            return 0.5 * v + 0.5 * (v1 + dt * rhs(v1))
        v2 = 0.75 * v + 0.25 * (v1 + dt * rhs(v1))
        return v / 3.0 + 2.0 / 3.0 * (v2 + dt * rhs(v2))

    out, v, t, n = [], v0.copy(), 0.0, 0
    for target in times:
        while t < target - 1e-12:
            dt = min(dt_max, target - t)
            v = step(v, dt)
            t += dt
            n += 1
        out.append(v.copy())
    return Solution(grid, dynamics, times, np.stack(out), n, float(min(dt_max, times.max() or dt_max)),
                    time.perf_counter() - t0,
                    dict(tube=tube, scheme=scheme, order=order, rk=rk, cfl=cfl))
