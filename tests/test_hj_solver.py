"""Level-set solver against closed forms: translation, distance minus time, tube vs set, convergence order."""
import numpy as np
import pytest

from bkediff_minimal.hj.dynamics import FiniteControlDynamics, constant_drift, integrator
from bkediff_minimal.hj.grid import uniform_grid
from bkediff_minimal.hj.solver import one_sided_derivatives, solve


def test_grid_spacing_nodes_and_bad_input():
    g = uniform_grid((0, 0), (25, 25), (101, 101))
    assert g.spacing == (0.25, 0.25)
    assert g.states.shape == (2, 101, 101)
    assert g.axes[0][-1] == 25.0
    p = uniform_grid(0, 1, 10, "periodic")
    assert p.spacing == (0.1,) and p.axes[0][-1] == pytest.approx(0.9)
    with pytest.raises(ValueError, match="boundary"):
        uniform_grid(0, 1, 10, "reflect")
    with pytest.raises(ValueError, match="hi"):
        uniform_grid(1, 0, 10)
    with pytest.raises(ValueError, match="3 nodes"):
        uniform_grid(0, 1, 2)


@pytest.mark.parametrize("axis", [0, 1])
def test_linear_extrapolation_is_exact_for_linear_functions(axis):
    g = uniform_grid((0, -1), (2, 3), (7, 9))
    x, y = g.states
    v = 2.0 * x - 3.0 * y + 1.0
    padded = g.pad(v, axis, 2)
    dx = g.spacing[axis]
    coord = (x, y)[axis]
    slope = (2.0, -3.0)[axis]
    # ghost nodes continue the linear function on both sides
    first = np.take(padded, [0], axis)
    last = np.take(padded, [-1], axis)
    np.testing.assert_allclose(first, np.take(v, [0], axis) - 2 * dx * slope)
    np.testing.assert_allclose(last, np.take(v, [-1], axis) + 2 * dx * slope)
    assert coord.shape == v.shape


def test_periodic_padding_wraps():
    g = uniform_grid(0, 1, 5, "periodic")
    v = np.arange(5.0)
    np.testing.assert_array_equal(g.pad(v, 0, 2), [3, 4, 0, 1, 2, 3, 4, 0, 1])


def test_interpolation_exact_for_bilinear_and_gradient_of_linear():
    g = uniform_grid((0, 0), (4, 4), (9, 9))
    x, y = g.states
    v = 1.0 + 2.0 * x - y + 0.5 * x * y
    for pt in [(0.3, 1.7), (3.9, 0.1), (2.0, 2.0)]:
        assert g.interpolate(v, pt) == pytest.approx(1 + 2 * pt[0] - pt[1] + 0.5 * pt[0] * pt[1])
    lin = 2.0 * x - y
    grad = g.gradient(lin)
    np.testing.assert_allclose(grad[0], 2.0)
    np.testing.assert_allclose(grad[1], -1.0)
    with pytest.raises(ValueError, match="point"):
        g.interpolate(v, (1.0,))


def test_eno2_derivatives_exact_for_quadratics():
    g = uniform_grid(-1, 1, 41)
    x = g.axes[0]
    dm, dp = one_sided_derivatives(g, x**2, order=2)
    inner = slice(2, -2)
    np.testing.assert_allclose(dm[0][inner], 2 * x[inner], atol=1e-12)
    np.testing.assert_allclose(dp[0][inner], 2 * x[inner], atol=1e-12)
    dm1, _ = one_sided_derivatives(g, x**2, order=1)
    assert np.abs(dm1[0][inner] - 2 * x[inner]).max() == pytest.approx(g.spacing[0])


@pytest.mark.parametrize("scheme", ["upwind", "lax_friedrichs"])
def test_constant_drift_translates_the_signed_distance(scheme):
    # x' = c: V(x, t) = l(x + c t) with l the signed distance to a disk (reach *set*, one control)
    g = uniform_grid((-2, -2), (2, 2), (81, 81))
    x, y = g.states
    c, r, t = np.array([0.5, -0.3]), 0.6, 1.0
    l = np.hypot(x, y) - r
    sol = solve(g, constant_drift(c), l, [t], tube=False, scheme=scheme, order=2, rk=2)
    exact = np.hypot(x + c[0] * t, y + c[1] * t) - r
    inside = (np.abs(x) < 1.2) & (np.abs(y) < 1.2)  # away from the outflow edges
    err = np.abs(sol.values[-1] - exact)[inside]
    assert err.max() < 3 * g.spacing[0]
    assert err.mean() < 0.3 * g.spacing[0]


@pytest.mark.parametrize("order,rk", [(1, 1), (2, 2), (2, 3)])
def test_distance_minus_time_1d(order, rk):
    # x' = u, |u| <= 1 (u in {-1, 0, 1}), reach target |x| <= r: V(x, t) = max(|x| - t, 0) - r (Hopf-Lax)
    g = uniform_grid(-2, 2, 201)
    x = g.axes[0]
    r, t = 0.5, 1.0
    sol = solve(g, integrator(1), np.abs(x) - r, [0.5, t], tube=True, order=order, rk=rk)
    exact = np.maximum(np.abs(x) - t, 0) - r
    err = np.abs(sol.values[-1] - exact)
    assert err.mean() < 0.2 * g.spacing[0] * 5
    assert err.max() < 0.05  # the convex kink at |x| = t is rounded off over a few cells
    np.testing.assert_allclose(sol.values[0], np.maximum(np.abs(x) - 0.5, 0) - r, atol=0.05)


def test_distance_minus_time_2d_max_norm():
    # u in {-1, 0, 1}^2: the velocity set is the max-norm unit box, so V = max(|x|_inf - t, 0) - r
    g = uniform_grid((-2, -2), (2, 2), (81, 81))
    x, y = g.states
    ninf = np.maximum(np.abs(x), np.abs(y))
    r, t = 0.4, 0.8
    sol = solve(g, integrator(2), ninf - r, [t], tube=True, order=1, rk=1)
    exact = np.maximum(ninf - t, 0) - r
    inner = ninf < 1.5  # the diagonal kinks of the max norm meet the extrapolated corners
    err = np.abs(sol.values[-1] - exact)[inner]
    assert err.mean() < 0.5 * g.spacing[0]
    assert err.max() < 0.15  # along the diagonal kinks first-order diffusion rounds the corner
    # the Euclidean distance is *not* the answer for a finite control set: it differs by far more
    assert np.abs(sol.values[-1] - (np.maximum(np.hypot(x, y) - t, 0) - r)).max() > 0.2


def test_tube_differs_from_set_and_both_match_closed_forms():
    # x' = 1, target |x| <= r: the set at t holds states *at* the target at time t, the tube those passing it
    g = uniform_grid(-3, 3, 301)
    x = g.axes[0]
    r, t = 0.25, 1.5
    l = np.abs(x) - r
    set_ = solve(g, constant_drift([1.0]), l, [t], tube=False).values[-1]
    tube = solve(g, constant_drift([1.0]), l, [t], tube=True).values[-1]
    exact_set = np.abs(x + t) - r
    exact_tube = np.where(x >= 0, x, np.where(x >= -t, 0.0, np.abs(x + t))) - r
    inner = np.abs(x) < 2.5
    smooth = inner & (np.abs(x + t) > 0.3)  # first-order numerical diffusion rounds the moving V-shaped kink
    assert np.abs(set_ - exact_set)[smooth].max() < 0.02
    assert np.abs(set_ - exact_set)[inner].max() < 0.1
    assert np.abs(tube - exact_tube)[inner].max() < 0.05
    assert np.all(tube <= set_ + 1e-9)  # the tube's value is the running minimum
    assert (tube <= 0).sum() > (set_ <= 0).sum()


def _advection_errors(order, rk, ns=(50, 100, 200, 400), scheme="upwind"):
    errs = []
    for n in ns:
        g = uniform_grid(0, 1, n, "periodic")
        x = g.axes[0]
        sol = solve(g, constant_drift([1.0]), np.sin(2 * np.pi * x), [0.5], tube=False, order=order, rk=rk,
                    cfl=0.5, scheme=scheme)
        errs.append(np.abs(sol.values[-1] - np.sin(2 * np.pi * (x + 0.5))).mean())
    errs = np.array(errs)
    return errs, np.log2(errs[:-1] / errs[1:])


def test_convergence_order_first_and_second():
    e1, p1 = _advection_errors(1, 1)
    e2, p2 = _advection_errors(2, 2)
    assert 0.85 < p1[-1] < 1.15  # first-order upwind
    assert p2[-1] > 1.7  # ENO2 + TVD-RK2
    assert p2[-1] > p1[-1] + 0.5
    assert np.all(e2 < e1)
    el, pl = _advection_errors(1, 1, scheme="lax_friedrichs")
    assert 0.85 < pl[-1] < 1.15


def test_cfl_and_bad_arguments():
    g = uniform_grid(0, 1, 11)
    v = np.zeros(11)
    with pytest.raises(ValueError, match="cfl"):
        solve(g, constant_drift([1.0]), v, [1.0], cfl=1.5)
    with pytest.raises(ValueError, match="rk"):
        solve(g, constant_drift([1.0]), v, [1.0], rk=4)
    with pytest.raises(ValueError, match="scheme"):
        solve(g, constant_drift([1.0]), v, [1.0], scheme="weno")
    with pytest.raises(ValueError, match="times"):
        solve(g, constant_drift([1.0]), v, [1.0, 0.5])
    with pytest.raises(ValueError, match="shape"):
        solve(g, constant_drift([1.0]), np.zeros(5), [1.0])
    with pytest.raises(ValueError, match="control_mode"):
        FiniteControlDynamics(lambda x, u: x, [[0.0]], "sup")
    sol = solve(g, constant_drift([2.0]), v, [1.0], cfl=0.5)
    assert sol.dt <= 0.5 * g.spacing[0] / 2.0 + 1e-12
