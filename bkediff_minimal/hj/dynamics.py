"""Dynamics with a finite control set and their Hamiltonian.

For x' = f(x, u), u in a finite set U = {u_1, ..., u_m}, the Hamiltonian of the level-set equation is::

    H(x, p) = max_{u in U} p . f(x, u)      (control_mode "max": the control keeps the state *out* of a set,
                                              the avoid / safety problem of Mitchell, Bayen and Tomlin 2005)
    H(x, p) = min_{u in U} p . f(x, u)      (control_mode "min": the control *drives* the state into a target).

Because U is finite, the optimum is found by enumeration, and every candidate p . f(x, u) is *linear* in p, which
makes an exact upwind (Godunov) discretisation of each candidate possible (see `bkediff_minimal.hj.solver`).
The velocities are tabulated once on the grid (time-invariant dynamics): ``velocities[j]`` is f(x, u_j) at every
node, shape ``(m, ndim, *grid.shape)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .grid import Grid

CONTROL_MODES = ("max", "min")


@dataclass(frozen=True)
class FiniteControlDynamics:
    """x' = f(x, u) with u in the rows of `controls`; `f(states, u)` maps ``(ndim, *shape)`` states to velocities."""

    f: Callable[[np.ndarray, np.ndarray], np.ndarray]
    controls: np.ndarray
    control_mode: str = "max"
    name: str = ""

    def __post_init__(self):
        u = np.atleast_2d(np.asarray(self.controls, float))
        if u.ndim != 2 or len(u) < 1:
            raise ValueError(f"controls must be a non-empty (m, k) array, got shape {np.shape(self.controls)}")
        if self.control_mode not in CONTROL_MODES:
            raise ValueError(f"control_mode={self.control_mode!r}; expected one of {CONTROL_MODES}")
        object.__setattr__(self, "controls", u)

    def velocities(self, grid: Grid) -> np.ndarray:
        """f(x, u_j) at every node, ``(m, ndim, *grid.shape)``."""
        x = grid.states
        v = np.stack([np.broadcast_to(np.asarray(self.f(x, u), float), x.shape) for u in self.controls])
        return np.ascontiguousarray(v)

    def velocity_at(self, x, u) -> np.ndarray:
        """f at one state `x` (shape ``(ndim,)``) under one control `u`."""
        x = np.asarray(x, float)
        return np.broadcast_to(np.asarray(self.f(x, np.asarray(u, float)), float), x.shape).copy()

    def hamiltonian(self, p: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """H = opt_u p . f(x, u) at every node, for costates `p` of shape ``(ndim, *shape)``."""
        h = np.einsum("md...,d...->m...", velocities, p)
        return h.max(0) if self.control_mode == "max" else h.min(0)

    def max_speed(self, velocities: np.ndarray, spacing) -> float:
        """``max over nodes of sum_i max_u |f_i| / dx_i``: the rate in the CFL condition dt * rate <= cfl."""
        per_axis = np.abs(velocities).max(0)  # (ndim, *shape)
        rate = sum(per_axis[i] / dx for i, dx in enumerate(spacing))
        return float(np.max(rate))


def integrator(n_dim: int, speeds=(-1.0, 0.0, 1.0), control_mode: str = "min") -> FiniteControlDynamics:
    """x' = u with u in the product of `speeds` per axis (with {-1, 0, 1}: the velocity set is the max-norm box,
    so the reachable set in time t is the max-norm ball of radius t: the closed-form test case)."""
    s = np.asarray(speeds, float)
    grid_u = np.stack(np.meshgrid(*([s] * n_dim), indexing="ij")).reshape(n_dim, -1).T
    return FiniteControlDynamics(lambda x, u: u.reshape(-1, *([1] * (x.ndim - 1))) * np.ones_like(x), grid_u,
                                 control_mode, name=f"integrator{n_dim}d")


def constant_drift(velocity) -> FiniteControlDynamics:
    """x' = c (one control): the level set is translated rigidly, V(x, t) = l(x + c t)."""
    c = np.asarray(velocity, float)
    return FiniteControlDynamics(lambda x, u: c.reshape(-1, *([1] * (x.ndim - 1))) * np.ones_like(x),
                                 np.zeros((1, 1)), "max", name="constant drift")
