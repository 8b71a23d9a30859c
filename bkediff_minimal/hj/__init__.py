"""Hamilton-Jacobi reachability for certified dispatch (the paper's Appendix, "Experiment 3"; docs/DESIGN.md,
"Hamilton-Jacobi safety filter").

A tiny functional core in the style of hj_reachability, one module per concept:

* `grid`: uniform grid, ghost nodes (linear extrapolation or periodic), interpolation;
* `dynamics`: dynamics with a finite control set and their Hamiltonian max_u (or min_u) p . f;
* `solver`: upwind / Lax-Friedrichs schemes, ENO2, TVD Runge-Kutta, CFL step; reachable sets and tubes;
* `filter`: the least-restrictive safety filter on a value function;
* `dispatch`: the (q_c, q_d) dispatch models (public example, paper's text) and the safety envelope;
* `line_filter`: the filter on the SimPy CONWIP line, its events and metrics.

The paper's composite score, which combines this part with forecasting and bottleneck detection, is
`claims.composite`.
"""
from .dispatch import (
    DispatchModel,
    EnvelopeConfig,
    dispatch_grid,
    envelope,
    failure_margin,
    paper_text_dynamics,
    public_dynamics,
    public_envelope_closed_form,
    safe_fraction,
)
from .dynamics import FiniteControlDynamics, constant_drift, integrator
from .filter import SafetyFilter
from .grid import Grid, uniform_grid
from .solver import Solution, solve

__all__ = ["DispatchModel", "EnvelopeConfig", "dispatch_grid", "envelope",
           "failure_margin", "paper_text_dynamics", "public_dynamics", "public_envelope_closed_form",
           "safe_fraction", "FiniteControlDynamics", "constant_drift", "integrator", "SafetyFilter", "Grid",
           "uniform_grid", "Solution", "solve"]
