"""Mercer spectra by Nyström against independent truths: closed-form spectra (Brownian motion, the exponential /
Matérn-1/2 kernel from its transcendental equation), quadrature of the kernel, known RKHS norms, Weyl decay."""
import numpy as np
import pytest
from scipy import integrate, optimize

from bkediff_minimal import spectra
from bkediff_minimal.kernels import matern, matern_gram, time_grid


def brownian_spectrum(n=257):
    t = np.linspace(0.0, 1.0, n)
    return t, spectra.mercer_spectrum(np.minimum.outer(t, t), t)


def test_brownian_motion_eigenpairs_match_closed_form():
    # k(s, t) = min(s, t) on [0, 1]: lambda_k = 1 / ((k - 1/2)^2 pi^2), e_k = sqrt(2) sin((k - 1/2) pi t)
    t, sp = brownian_spectrum()
    k = np.arange(1, 9)
    exact = 1.0 / ((k - 0.5) ** 2 * np.pi**2)
    np.testing.assert_allclose(sp.eigenvalues[:8], exact, rtol=1e-3)  # error ~ (k h)^2
    ef = np.sqrt(2) * np.sin(np.outer(t, (k - 0.5) * np.pi))
    np.testing.assert_allclose(sp.eigenfunctions[:, :8], ef, atol=1e-3)


def exponential_kernel_eigenvalues(length_scale, n):
    """Eigenvalues of exp(-|s - t|/l) on an interval of length 1 (Van Trees 1968, Sec. 3.4; R&W Sec. 4.3):
    on [-T, T], T = 1/2, a = 1/l, lambda = 2a / (a^2 + w^2) with w tan(w T) = a (even) or w cot(w T) = -a (odd)."""
    a, T = 1.0 / length_scale, 0.5
    even = lambda w: w * np.sin(w * T) - a * np.cos(w * T)
    odd = lambda w: w * np.cos(w * T) + a * np.sin(w * T)
    roots = []
    for m in range(n):
        lo, hi = m * np.pi / T, (m + 0.5) * np.pi / T  # w T in (m pi, m pi + pi/2): one even root
        roots.append(optimize.brentq(even, lo + 1e-12, hi - 1e-12))
        lo, hi = (m + 0.5) * np.pi / T, (m + 1) * np.pi / T
        roots.append(optimize.brentq(odd, lo + 1e-12, hi - 1e-12))
    w = np.sort(roots)[:n]
    return 2 * a / (a**2 + w**2)


@pytest.mark.parametrize("length_scale", [0.3, 1.0])
def test_exponential_kernel_eigenvalues_match_transcendental_equation(length_scale):
    t = time_grid(401)
    lam = spectra.nystrom_eigenvalues(matern_gram(t, nu=0.5, length_scale=length_scale), t)
    np.testing.assert_allclose(lam[:10], exponential_kernel_eigenvalues(length_scale, 10), rtol=2e-3)
    np.testing.assert_allclose(spectra.matern_spectrum(41, 0.5, length_scale).eigenvalues,
                               spectra.nystrom_eigenvalues(matern_gram(time_grid(41), 0.5, length_scale),
                                                           time_grid(41)))


@pytest.mark.parametrize("nu, variance", [(0.5, 1.0), (1.5, 2.0), (2.5, 0.7), (1.2, 1.3)])
def test_trace_equals_variance_times_length(nu, variance):
    sp = spectra.matern_spectrum(33, nu=nu, length_scale=0.3, variance=variance)
    assert spectra.trace(sp.eigenvalues) == pytest.approx(variance, rel=1e-10)
    # a non-uniform grid on [0, 2]: Tr(C) = int_0^2 k(t, t) dt = 2 sigma^2
    t = np.sort(np.concatenate([[0.0, 2.0], np.random.default_rng(0).uniform(0, 2, 40)]))
    lam = spectra.mercer_spectrum(matern_gram(t, nu=nu, length_scale=0.3, variance=variance), t).eigenvalues
    assert spectra.trace(lam) == pytest.approx(2 * variance, rel=1e-10)


def test_hilbert_schmidt_norm_is_double_integral_of_k_squared():
    l, v = 0.3, 1.0
    # int_0^1 int_0^1 k(|s - t|)^2 ds dt = 2 int_0^1 (1 - r) k(r)^2 dr (exact for a stationary kernel)
    exact, _ = integrate.quad(lambda r: 2 * (1 - r) * matern(r, 1.5, l, v) ** 2, 0, 1, epsabs=1e-13)
    errs = []
    for n in (65, 257):
        lam = spectra.matern_spectrum(n, 1.5, l, v).eigenvalues
        errs.append(abs(spectra.hilbert_schmidt_norm(lam) ** 2 - exact))
    assert errs[-1] < 5e-5 * exact
    assert errs[-1] < errs[0] / 8  # trapezoid: second order in the grid step


def test_operator_norm_and_gram_convention():
    sp = spectra.matern_spectrum(513, 1.5, 0.3)
    assert spectra.operator_norm(sp.eigenvalues) == sp.eigenvalues[0]
    g = spectra.gram_eigenvalues(matern_gram(time_grid(513)))
    assert spectra.trace(g) == pytest.approx(513.0)
    # raw Gram eigenvalues are about (n - 1) times the operator's (cell width 1/(n - 1))
    np.testing.assert_allclose(g[:5] / 512, sp.eigenvalues[:5], rtol=1e-2)  # O(1/n): end weights


@pytest.mark.parametrize("nu, theory", [(0.5, -2.0), (1.5, -4.0), (2.5, -6.0)])
def test_decay_exponent_approaches_minus_two_nu_plus_one(nu, theory):
    t = time_grid(513)
    lam = spectra.nystrom_eigenvalues(matern_gram(t, nu=nu, length_scale=0.3), t)
    fit = spectra.decay_exponent(lam, 40, 120)
    assert abs(fit.slope - theory) < 0.2, fit
    # and it is NOT the paper's k^-3 for nu = 3/2
    if nu == 1.5:
        assert abs(fit.slope + 3.0) > 0.8
    # a pure power law is fitted exactly
    k = np.arange(1, 51)
    assert spectra.decay_exponent(3.0 * k**-2.5, 5, 50).slope == pytest.approx(-2.5)


def test_effective_rank():
    assert spectra.effective_rank(np.ones(7)) == pytest.approx(7.0)
    assert spectra.effective_rank(np.array([2.0, 0.0, 0.0])) == pytest.approx(1.0)
    lam = spectra.matern_spectrum(64, 1.5, 0.3).eigenvalues
    assert spectra.effective_rank(lam) == pytest.approx(spectra.effective_rank(5.0 * lam))  # scale invariant
    assert 1.0 < spectra.effective_rank(lam) < 64
    with pytest.raises(ValueError, match="zero operator"):
        spectra.effective_rank(np.zeros(3))


def test_best_n_term_error_matches_direct_l2_error_and_beats_other_rank_n():
    sp = spectra.matern_spectrum(129, 1.5, 0.3)
    K = matern_gram(sp.t, 1.5, 0.3)
    w = sp.weights

    def l2(D):  # || D ||_{L^2([0,1]^2)} by the same quadrature
        return np.sqrt(np.sum(w[:, None] * w[None, :] * D**2))

    rng = np.random.default_rng(1)
    for N in (0, 1, 3, 8):
        err = spectra.best_n_term_error(sp.eigenvalues, N)
        assert err == pytest.approx(l2(K - sp.kernel_truncation(N)), rel=1e-8, abs=1e-12)
        if N:
            # another rank-N kernel: the Mercer sum with perturbed eigenfunctions (orthonormalized in L^2_w)
            E = sp.eigenfunctions[:, :N] + 0.05 * rng.standard_normal((sp.n, N))
            Q, _ = np.linalg.qr(np.sqrt(w)[:, None] * E)
            F = Q / np.sqrt(w)[:, None]
            Kt = (F * sp.eigenvalues[:N]) @ F.T
            assert l2(K - Kt) > err
    assert spectra.best_n_term_error(sp.eigenvalues, sp.n) == 0.0


def test_cameron_martin_spectral_equals_discrete_without_truncation():
    t = time_grid(40)
    K = matern_gram(t, 1.5, 0.3)
    sp = spectra.mercer_spectrum(K, t)
    h = np.sin(2 * np.pi * t) + t**2
    a = spectra.cameron_martin_norm_sq(h, sp, rtol=0.0)
    b = spectra.cameron_martin_norm_sq_gram(h, K)
    assert a == pytest.approx(b, rel=1e-6)
    # batched (B, t_p, channels)
    H = np.stack([np.stack([h, 2 * h], -1), np.stack([-h, 0 * h], -1)])
    np.testing.assert_allclose(spectra.cameron_martin_norm_sq_gram(H, K), [5 * b, b], rtol=1e-10)
    np.testing.assert_allclose(spectra.cameron_martin_norm_sq(H, sp, rtol=0.0), [5 * a, a], rtol=1e-10)


def test_cameron_martin_norm_brownian_motion_is_dirichlet_energy():
    # RKHS of min(s, t) on (0, 1]: {h(0) = 0, h' in L^2}, ||h||^2 = int h'^2. h = sin(pi t / 2): pi^2 / 8
    n = 256
    t = np.arange(1, n + 1) / n
    K = np.minimum.outer(t, t)
    h = np.sin(np.pi * t / 2)
    exact = np.pi**2 / 8
    assert spectra.cameron_martin_norm_sq_gram(h, K) == pytest.approx(exact, rel=1e-4)
    sp = spectra.mercer_spectrum(K, t)
    assert spectra.cameron_martin_norm_sq(h, sp, rtol=1e-12) == pytest.approx(exact, rel=1e-3)


def test_cameron_martin_norm_exponential_kernel_closed_form():
    # RKHS of sigma^2 exp(-|s-t|/l) on [0, 1]: ||h||^2 = [ (1/l) int h^2 + l int h'^2 + h(0)^2 + h(1)^2 ] / (2 sigma^2)
    l, v = 0.4, 1.5
    t = time_grid(1025)
    K = matern_gram(t, 0.5, l, v)
    h, dh = np.cos(3 * t) + t, -3 * np.sin(3 * t) + 1
    i_h2 = integrate.quad(lambda s: (np.cos(3 * s) + s) ** 2, 0, 1)[0]
    i_dh2 = integrate.quad(lambda s: (-3 * np.sin(3 * s) + 1) ** 2, 0, 1)[0]
    exact = (i_h2 / l + l * i_dh2 + h[0] ** 2 + h[-1] ** 2) / (2 * v)
    assert spectra.cameron_martin_norm_sq_gram(h, K) == pytest.approx(exact, rel=1e-4)
    assert dh.shape == h.shape


def test_coefficients_reconstruct_and_covariance():
    sp = spectra.matern_spectrum(30, 1.5, 0.3)
    w = sp.weights
    gram = sp.eigenfunctions.T @ (w[:, None] * sp.eigenfunctions)
    np.testing.assert_allclose(gram, np.eye(30), atol=1e-9)  # orthonormal in L^2_w
    h = np.random.default_rng(0).standard_normal(30)
    np.testing.assert_allclose(sp.reconstruct(sp.coefficients(h)), h, atol=1e-10)
    # Phi Lambda Phi^T = K: the Karhunen-Loeve sum with all modes has exactly the Gram covariance
    K = matern_gram(sp.t, 1.5, 0.3)
    np.testing.assert_allclose(sp.kernel_truncation(30), K, atol=1e-10)
    # batched layout (..., t_p, channels)
    H = np.random.default_rng(1).standard_normal((4, 30, 2))
    np.testing.assert_allclose(sp.reconstruct(sp.coefficients(H)), H, atol=1e-10)


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match="strictly increasing"):
        spectra.quadrature_weights([0.0, 0.5, 0.5, 1.0])
    with pytest.raises(ValueError, match="rule"):
        spectra.quadrature_weights([0.0, 1.0], rule="simpson")
    with pytest.raises(ValueError, match="square"):
        spectra.mercer_spectrum(np.ones((3, 2)), [0.0, 0.5, 1.0])
    with pytest.raises(ValueError, match="symmetric"):
        spectra.mercer_spectrum(np.array([[1.0, 0.5], [0.0, 1.0]]), [0.0, 1.0])
    with pytest.raises(ValueError, match="grid t has"):
        spectra.mercer_spectrum(np.eye(3), [0.0, 1.0])
    with pytest.raises(ValueError, match=">= 0"):
        spectra.trace([1.0, -0.5])
    with pytest.raises(ValueError, match="k_min"):
        spectra.decay_exponent(np.ones(10), 5, 3)
    with pytest.raises(ValueError, match="> 0 to fit"):
        spectra.decay_exponent(np.array([1.0, 0.5, 0.0]), 1, 3)
    with pytest.raises(ValueError, match="N must be"):
        spectra.best_n_term_error(np.ones(3), 4)
    with pytest.raises(ValueError, match="descending"):
        spectra.best_n_term_error(np.array([1.0, 2.0]), 1)
    sp = spectra.matern_spectrum(8)
    with pytest.raises(ValueError, match="rtol"):
        spectra.cameron_martin_norm_sq(np.ones(8), sp, rtol=1.5)
    with pytest.raises(ValueError, match="t_p=8"):
        spectra.cameron_martin_norm_sq(np.ones(9), sp)
    with pytest.raises(ValueError, match="t_p=8"):
        spectra.cameron_martin_norm_sq_gram(np.ones(9), matern_gram(time_grid(8)))


def test_shift_kl_and_total_variation_against_monte_carlo_and_closed_form():
    from scipy import stats

    t = time_grid(9)
    K = matern_gram(t, 1.5, 0.3)
    h = 0.3 * np.cos(np.pi * t)
    kl = spectra.shift_kl(h, K)
    rng = np.random.default_rng(0)
    x = rng.multivariate_normal(h, K, size=200_000)
    p, q = stats.multivariate_normal(h, K), stats.multivariate_normal(np.zeros(9), K)
    llr = p.logpdf(x) - q.logpdf(x)
    assert abs(llr.mean() - kl) < 4.5 * llr.std() / np.sqrt(x.shape[0])
    # TV = P_h(llr > 0) - P_0(llr > 0), estimated by MC under both measures
    y = rng.multivariate_normal(np.zeros(9), K, size=200_000)
    tv_mc = np.mean(llr > 0) - np.mean(p.logpdf(y) - q.logpdf(y) > 0)
    assert abs(spectra.shift_total_variation(h, K) - tv_mc) < 0.005
    assert spectra.gaussian_kl(K, K, mean0=h) == pytest.approx(kl, rel=1e-8)


def test_gaussian_kl_closed_form_1d_and_zero():
    S0, S1 = np.array([[2.0]]), np.array([[0.5]])
    exact = 0.5 * (2.0 / 0.5 - 1 + 1.0**2 / 0.5 + np.log(0.5 / 2.0))
    assert spectra.gaussian_kl(S0, S1, mean0=[1.0]) == pytest.approx(exact)
    K = matern_gram(time_grid(6))
    assert spectra.gaussian_kl(K, K) == pytest.approx(0.0, abs=1e-9)


def test_regularity_measures():
    t = np.linspace(0, 1, 2001)
    x = np.sin(2 * np.pi * t)
    assert spectra.h1_seminorm_sq(x, t) == pytest.approx(2 * np.pi**2, rel=1e-5)  # int (2 pi cos)^2 = 2 pi^2
    assert spectra.quadratic_variation(x, t) < 1e-2  # C^1 path: -> 0 with the step
    bm = np.concatenate([[0.0], np.cumsum(np.random.default_rng(0).standard_normal(2000) * np.sqrt(1 / 2000))])
    assert spectra.quadratic_variation(bm, t) == pytest.approx(1.0, abs=0.1)  # Brownian: QV = 1 on [0, 1]
    X = np.stack([x, 2 * x], -1)[None]
    np.testing.assert_allclose(spectra.h1_seminorm_sq(X, t), [5 * 2 * np.pi**2], rtol=1e-5)
    assert spectra.growth_exponent([10, 20, 40], [3.0, 12.0, 48.0]) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="t_p=2001"):
        spectra.quadratic_variation(np.ones(5), t)
    with pytest.raises(ValueError, match="> 0"):
        spectra.growth_exponent([1, 2], [1.0, 0.0])


def test_scalar_input_is_rejected_with_a_clear_error():
    sp = spectra.matern_spectrum(5)
    with pytest.raises(ValueError, match="t_p=5"):
        sp.coefficients(1.0)
    with pytest.raises(ValueError, match="t_p=5"):
        spectra.cameron_martin_norm_sq_gram(1.0, matern_gram(time_grid(5)))
