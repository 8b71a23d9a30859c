import numpy as np
import pytest

from bkediff_minimal.kernels import (
    CholeskyError,
    matern,
    matern_bessel,
    matern_gram,
    stable_cholesky,
    time_grid,
)

R = np.linspace(0.0, 3.0, 61)


@pytest.mark.parametrize("nu", [0.5, 1.5, 2.5])
@pytest.mark.parametrize("ell", [0.1, 0.3, 2.0])
def test_closed_forms_agree_with_bessel(nu, ell):
    np.testing.assert_allclose(matern(R, nu, ell, 2.0), matern_bessel(R, nu, ell, 2.0), rtol=1e-10, atol=1e-14)


def test_matern_half_is_exponential_and_large_nu_tends_to_squared_exponential():
    np.testing.assert_allclose(matern(R, 0.5, 0.7), np.exp(-R / 0.7), rtol=1e-13)
    # nu -> infinity: k -> exp(-r^2 / (2 l^2)) (Rasmussen & Williams, sec. 4.2.1)
    np.testing.assert_allclose(matern_bessel(R, 60.0, 0.5), np.exp(-R**2 / (2 * 0.25)), atol=5e-3)


def test_matern32_textbook_values():
    # k(r) = (1 + sqrt3 r/l) exp(-sqrt3 r/l) at r = l: (1 + sqrt3) e^{-sqrt3}
    assert matern(0.3, 1.5, 0.3) == pytest.approx((1 + np.sqrt(3)) * np.exp(-np.sqrt(3)), rel=1e-14)
    assert matern(0.0, 1.5, 0.3, 2.0) == 2.0


def test_general_nu_between_half_integers_is_monotone_in_nu():
    # at fixed r > 0 and l, a smoother kernel (larger nu) has larger correlation at short range
    vals = [matern_bessel(0.05, nu, 0.3) for nu in (0.5, 1.0, 1.5, 2.0, 2.5)]
    assert np.all(np.diff(np.ravel(vals)) > 0)


def test_gram_is_symmetric_psd_with_unit_diagonal():
    K = matern_gram(time_grid(16), 1.5, 0.3, 1.0)
    assert np.allclose(K, K.T) and np.allclose(np.diag(K), 1.0)
    assert np.linalg.eigvalsh(K).min() > 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(length_scale=0.0), "length_scale"),
        (dict(length_scale=-1.0), "length_scale"),
        (dict(variance=0.0), "variance"),
        (dict(nu=-0.5), "nu"),
    ],
)
def test_bad_kernel_arguments_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        matern_gram(time_grid(8), **kwargs)


@pytest.mark.parametrize("t, match", [([], "non-empty"), ([0.0, 0.5, 0.2], "increasing"), ([0.0, np.nan], "finite")])
def test_bad_grids(t, match):
    with pytest.raises(ValueError, match=match):
        matern_gram(np.array(t, dtype=float))


def test_time_grid():
    np.testing.assert_allclose(time_grid(5), [0, 0.25, 0.5, 0.75, 1.0])
    with pytest.raises(ValueError, match="t_p"):
        time_grid(1)


def test_stable_cholesky_no_jitter_when_not_needed():
    K = matern_gram(time_grid(16))
    L, jitter = stable_cholesky(K)
    assert jitter == 0.0
    np.testing.assert_allclose(L @ L.T, K, atol=1e-12)


def test_stable_cholesky_reports_smallest_jitter_for_singular_psd():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((10, 3))
    K = A @ A.T  # rank 3: not strictly positive definite
    L, jitter = stable_cholesky(K)
    assert jitter > 0
    scale = np.mean(np.diag(K))
    # the ladder is geometric in factors of 10; one rung lower must fail
    with pytest.raises(CholeskyError):
        stable_cholesky(K, max_jitter=jitter / scale / 10)
    np.testing.assert_allclose(L @ L.T, K + jitter * np.eye(10), atol=1e-9)


def test_stable_cholesky_rejects_indefinite_and_malformed():
    K = np.diag([1.0, -1.0, 1.0])
    with pytest.raises(CholeskyError, match="smallest eigenvalue"):
        stable_cholesky(K, name="K")
    with pytest.raises(ValueError, match="symmetric"):
        stable_cholesky(np.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="square"):
        stable_cholesky(np.ones((2, 3)))
