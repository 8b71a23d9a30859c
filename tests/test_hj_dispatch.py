"""The dispatch envelope against its closed form, and the paper-text model's properties."""
import numpy as np
import pytest

from bkediff_minimal.hj.dispatch import (
    DispatchModel,
    dispatch_grid,
    envelope,
    failure_margin,
    paper_text_dynamics,
    public_dynamics,
    public_envelope_closed_form,
    safe_fraction,
)


def test_failure_margin_sign_and_zero_horizon_fraction():
    g = dispatch_grid()
    l = failure_margin(g)
    qc, qd = g.states
    fail = (qc > 20) | (qd < 1)
    assert np.all(l[fail] < 0) and np.all(l[~fail] >= 0)
    # at T = 0 the certified set is {l > 0}: 80 q_c nodes below 20 times 96 q_d nodes above 1
    assert safe_fraction(l) == pytest.approx(80 * 96 / 101**2)


@pytest.mark.parametrize("order,rk", [(1, 1), (2, 2)])
def test_public_envelope_matches_closed_form(order, rk):
    horizons = [0.0, 8.0, 16.0, 40.0]
    sol = envelope(horizons, order=order, rk=rk)
    g = sol.grid
    for T, v in zip(horizons, sol.values):
        exact = public_envelope_closed_form(g, T)
        assert np.abs(v - exact).max() < 0.05
        # the certified fraction agrees to within one grid line of nodes
        assert abs(safe_fraction(v) - safe_fraction(exact)) <= 101 / 101**2 + 1e-12


def test_safe_fraction_decreases_with_horizon_in_both_models():
    T = np.linspace(0, 40, 5)
    for dyn in ("public", "paper", "paper_uncontrolled"):
        fr = [safe_fraction(v) for v in envelope(T, dynamics=dyn).values]
        assert np.all(np.diff(fr) <= 1e-12)
        assert fr[-1] < fr[0]
    # release gating is a control: it can only enlarge the certified set of the uncontrolled field
    a = envelope([20.0], dynamics="paper").values[-1]
    b = envelope([20.0], dynamics="paper_uncontrolled").values[-1]
    assert np.all(a >= b - 1e-9)


def test_dynamics_tables():
    g = dispatch_grid(11, 25.0)
    v = public_dynamics().velocities(g)
    # controls ordered (1,1), (1,0), (0,1), (0,0)
    np.testing.assert_allclose(v[:, 0, 3, 3], [1 - 0.715, 1 - 0.715, 1.0, 1.0])
    np.testing.assert_allclose(v[:, 1, 3, 3], [0.715 - 1.3, 0.715, -1.3, 0.0])
    w = paper_text_dynamics().velocities(g)
    np.testing.assert_allclose(w[:, :, 0, 0], [[1.0, 0.0], [0.0, 0.0]])  # both queues empty: only arrivals
    np.testing.assert_allclose(w[:, :, 3, 3], [[1 - 0.715, 0.715 - 1.3], [-0.715, 0.715 - 1.3]])


def test_bad_arguments():
    with pytest.raises(ValueError, match="dynamics"):
        envelope([1.0], dynamics="lqr")
    with pytest.raises(ValueError, match="mu_c"):
        DispatchModel(mu_c=0.0)
    with pytest.raises(ValueError, match="arrival_rate >= mu_c"):
        public_envelope_closed_form(dispatch_grid(), 1.0, DispatchModel(arrival_rate=0.5))
