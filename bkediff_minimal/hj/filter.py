"""The least-restrictive safety filter built on a value function on a grid.

Given the avoid tube V(., T) (`bkediff_minimal.hj.solver`, tube mode, H = max_u grad V . f), the filter keeps a
nominal decision u_nom while the state is comfortably inside the envelope and overrides it only near or beyond
its edge (Mitchell, Bayen and Tomlin 2005; the "least-restrictive" law of safety filters)::

    u(x) = u_nom                                 if V(x) > margin
    u(x) = argmax_{u in U} grad V(x) . f(x, u)   otherwise (ties go to u_nom, so the filter changes nothing
                                                  when the nominal decision is already optimal)

V and grad V at an off-grid state come from multilinear interpolation of the node values and of their central
differences. `margin` >= 0 buys robustness to the one-step delay of a sampled-data filter and to the gap between
the 2-D fluid model and the real line.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import UserError, check_number
from .dynamics import FiniteControlDynamics
from .grid import Grid


@dataclass
class SafetyFilter:
    """Least-restrictive filter: `grid`, tube values `values` on it, the `dynamics` they were solved with."""

    grid: Grid
    values: np.ndarray
    dynamics: FiniteControlDynamics
    margin: float = 0.0
    tie_tol: float = 1e-6
    _grad: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.values = np.asarray(self.values, float)
        if self.values.shape != self.grid.shape:
            raise ValueError(f"values has shape {self.values.shape}; the grid has shape {self.grid.shape}")
        self.margin = check_number("margin", self.margin, 0.0)
        self.tie_tol = check_number("tie_tol", self.tie_tol, 0.0)
        if not np.all(np.isfinite(self.values)):
            raise UserError("the value function is not finite", "values", self.values[~np.isfinite(self.values)][:3],
                            "finite node values")
        self._grad = self.grid.gradient(self.values)
        self._stack = np.concatenate([self.values[None], self._grad])  # one interpolation for V and grad V

    def value(self, x) -> float:
        """V at state `x` (interpolated)."""
        return self.grid.interpolate(self.values, x)

    def gradient(self, x) -> np.ndarray:
        """grad V at state `x` (interpolated central differences)."""
        return self.grid.interpolate(self._grad, x)

    def control_index(self, u) -> int:
        """Row of `dynamics.controls` equal to `u` (raises if `u` is not an admissible control)."""
        hit = np.flatnonzero(np.all(np.isclose(self.dynamics.controls, np.asarray(u, float)), axis=1))
        if len(hit) == 0:
            raise ValueError(f"u={tuple(u)!r} is not one of the controls {self.dynamics.controls.tolist()}")
        return int(hit[0])

    def certified_controls(self, x) -> np.ndarray:
        """Indices of the controls that maximise grad V(x) . f(x, u) (up to `tie_tol`)."""
        p = self.gradient(x)
        h = np.array([self.dynamics.velocity_at(x, u) @ p for u in self.dynamics.controls])
        return np.flatnonzero(h >= h.max() - self.tie_tol)

    def __call__(self, x, u_nominal) -> tuple[np.ndarray, bool]:
        """The filtered control at state `x` and whether the filter overrode `u_nominal`."""
        nominal = self.control_index(u_nominal)
        vg = self.grid.interpolate(self._stack, x)
        if vg[0] > self.margin:
            return self.dynamics.controls[nominal], False
        h = np.array([self.dynamics.velocity_at(x, u) @ vg[1:] for u in self.dynamics.controls])
        best = np.flatnonzero(h >= h.max() - self.tie_tol)
        chosen = nominal if nominal in best else int(best[0])
        return self.dynamics.controls[chosen], chosen != nominal
