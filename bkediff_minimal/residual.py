"""Kolmogorov residuals, Hutchinson traces with colored probes, and the inter-step drift of a reverse chain.

Two operators (docs/DESIGN.md, "The Kolmogorov residual"), both on functions of a chunk x of shape (B, t_p, d) and the
OU time s (dX = -X/2 ds + dW^C, abar = e^{-s}), C = K (x) I_d the noise covariance:

* the paper's forward operator (eq. kolmogorov_residual / bke_constraint),

      R_fwd[u](x, s) = d_s u + <-x/2, grad_x u> + 1/2 Tr(C Hess_x u),

  zero for every forward expectation u(x, s) = E[f(X_t) | X_s = x] (`ou_linear_expectation` and
  `ou_quadratic_expectation` give closed forms);

* the reverse-time operator for a denoiser. The posterior mean h(x, s) = E[X_0 | X_s = x] is the backward
  expectation of the time-reversed diffusion dY = (Y/2 + C grad log p) dtau + dW^C, so it solves that
  diffusion's backward Kolmogorov equation in s,

      d_s h = <x/2 + C grad log p_s(x), grad h> + 1/2 Tr(C Hess h),

  and Tweedie's formula with colored noise gives C grad log p_s(x) = -eta(x, s)/sqrt(1 - e^{-s}) and
  h = (x - sqrt(1 - e^{-s}) eta)/e^{-s/2}. With the network's eta_theta in both places,

      R_rev[theta](x, s) = d_s h_theta - <x/2 - eta_theta/sqrt(1 - e^{-s}), grad h_theta> - 1/2 Tr(C Hess h_theta)

  component-wise (one scalar equation per entry of h), zero for the exact denoiser. `kolmogorov_residual`
  reports its H-norm, ||R||_H^2 = sum_i w_i sum_j R_ij^2 with trapezoid weights w on the time grid.

Derivatives come from forward-mode autodiff (torch.func.jvp): d_s by a tangent in s, the drift term as one
directional derivative, and Tr(C Hess) as the sum of second directional derivatives along the columns of the
factor of C (exact, t_p d directions) or, unbiasedly, their mean along colored probes z = L xi with
E[z z^T] = C (Hutchinson). Everything is batched: a batch is replicated once per direction.

A network trained on integer steps becomes a function of continuous s through `continuous_eps`: the step is the
piecewise-linear interpolation of s -> t between the schedule's s_t = -log abar_t, fed to the network as a float
(Diffusion Policy's sinusoidal step embedding is smooth in t). We chose this over finite differences in s because
it keeps every derivative exact for the function actually evaluated (no step-size to tune); the price is that
d_s is piecewise constant in its dependence on the interpolation (kinks at integer steps).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch.func import jvp

from .noise import GaussianNoise
from .spectra import quadrature_weights

EpsS = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


# ------------------------------------------------------------------------------------------ helpers
def continuous_eps(eps_model, schedule, cond=None) -> EpsS:
    """``eps_s(x, s)`` from a step-indexed ``eps_model(x, t, cond)``: t = schedule.step_of_s(s) (fractional)."""
    def eps_s(x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        c = cond
        if c is not None and c.shape[0] != x.shape[0]:  # the residual replicates the batch per direction
            c = c.repeat(x.shape[0] // c.shape[0], *([1] * (c.ndim - 1)))
        return eps_model(x, schedule.step_of_s(s).to(x.dtype), c)
    return eps_s


def posterior_mean_from_eps(eps_s: EpsS, x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """h(x, s) = (x - sqrt(1 - e^{-s}) eta(x, s)) / e^{-s/2} (Tweedie, colored noise)."""
    sv = s.view(-1, *([1] * (x.ndim - 1)))
    return (x - torch.sqrt(-torch.expm1(-sv)) * eps_s(x, s)) * torch.exp(sv / 2)


def h_norm(v: torch.Tensor) -> torch.Tensor:
    """H = L^2([0, 1], R^d) norm of a (B, t_p, d) field on the grid t_i = i/(t_p-1), trapezoid weights: (B,)."""
    t_p = v.shape[-2]
    w = torch.as_tensor(quadrature_weights(np.linspace(0.0, 1.0, t_p)), dtype=v.dtype, device=v.device)
    return torch.sqrt((w[:, None] * v**2).sum((-2, -1)))


def _check_xs(x: torch.Tensor, s, noise: GaussianNoise) -> torch.Tensor:
    if x.ndim != 3 or x.shape[1] != noise.t_p:
        raise ValueError(f"x must have shape (B, t_p={noise.t_p}, d), got {tuple(x.shape)}")
    s = torch.as_tensor(s, dtype=x.dtype)
    if s.ndim == 0:
        s = s.expand(x.shape[0])
    if s.shape != (x.shape[0],):
        raise ValueError(f"s must be a scalar or have shape (B={x.shape[0]},), got {tuple(s.shape)}")
    if not bool(torch.all(s > 0)):
        raise ValueError("s must be > 0 (the reverse residual divides by sqrt(1 - e^{-s}))")
    return s.clone()  # an expanded s shares memory, which forward-mode AD cannot take as a primal


def trace_directions(noise: GaussianNoise, d: int, probes: str = "exact", n_probes: int = 8,
                     generator: torch.Generator | None = None, dtype=torch.float32) -> torch.Tensor:
    """Directions z_k (m, t_p, d) with sum_k z_k z_k^T = C (x) I ('exact': m = t_p d columns of the factor) or
    E[z z^T] = C (x) I ('gaussian': z = L xi; 'rademacher': z = L rho, rho = +-1), m = n_probes."""
    t_p = noise.t_p
    if probes == "exact":
        Lf = noise.L64.to(dtype)  # columns of L (x) I_d: channel j carries column k of L
        Z = torch.zeros(t_p, d, t_p, d, dtype=dtype)
        for j in range(d):
            Z[:, j, :, j] = Lf.T
        return Z.reshape(t_p * d, t_p, d)
    if int(n_probes) != n_probes or n_probes < 1:
        raise ValueError(f"n_probes must be an integer >= 1, got {n_probes!r}")
    if probes == "gaussian":
        xi = torch.randn((n_probes, t_p, d), generator=generator, dtype=dtype)
    elif probes == "rademacher":
        xi = torch.randint(0, 2, (n_probes, t_p, d), generator=generator).to(dtype) * 2 - 1
    else:
        raise ValueError(f"probes must be 'exact', 'gaussian' or 'rademacher', got {probes!r}")
    return noise.color(xi)


def trace_C_hessian(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, noise: GaussianNoise,
                    probes: str = "exact", n_probes: int = 8, generator: torch.Generator | None = None,
                    chunk: int | None = None, reduce: bool = True,
                    directions: torch.Tensor | None = None) -> torch.Tensor:
    """Tr(C Hess fn(x)) for each output entry of a batched fn: (B, t_p, d) -> (B, ...), shape (B, ...).

    Sum ('exact') or mean (Hutchinson) over directions z of the second directional derivative d^2/de^2
    fn(x + e z) = z^T Hess z. The Hutchinson estimate is unbiased: E[z^T H z] = Tr(H E[z z^T]) = Tr(C H).
    ``reduce=False`` returns the per-direction values (m, B, ...) instead (single-probe estimates for
    Hutchinson, the terms of the exact sum otherwise).

    The directions are drawn here (`trace_directions`, one set shared by every row) unless `directions` (m, B, t_p,
    d) gives each row its own: rows of several independent estimates (e.g. episodes, each with its own probes) then
    go through the network in one batch. `probes` still says how they combine (sum for 'exact', mean otherwise).
    """
    B, d = x.shape[0], x.shape[-1]
    if directions is None:
        Z = trace_directions(noise, d, probes, n_probes, generator, x.dtype).to(x.device)
    else:
        Z = directions.to(device=x.device, dtype=x.dtype)
        if Z.ndim != 4 or Z.shape[1] != B or Z.shape[2:] != x.shape[1:]:
            raise ValueError(f"directions must be (m, B={B}, {x.shape[1]}, {d}), got {tuple(Z.shape)}")
    m = Z.shape[0]
    chunk = m if chunk is None else int(chunk)
    parts = []
    for i in range(0, m, chunk):
        Zc = Z[i:i + chunk]
        k = Zc.shape[0]
        X = x.repeat(k, 1, 1)  # row j * B + b is row b of x under the j-th direction
        V = Zc.repeat_interleave(B, dim=0) if directions is None else Zc.reshape(k * B, *Zc.shape[2:])
        second = jvp(lambda y: jvp(fn, (y,), (V,))[1], (X,), (V,))[1]  # noqa: B023 - called right here
        parts.append(second.reshape(k, B, *second.shape[1:]))
    per = torch.cat(parts)
    if not reduce:
        return per
    return per.sum(0) if probes == "exact" else per.mean(0)


# --------------------------------------------------------------------------------- forward operator
def forward_residual(u: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], x: torch.Tensor, s,
                     noise: GaussianNoise, probes: str = "exact", n_probes: int = 8,
                     generator: torch.Generator | None = None, return_terms: bool = False,
                     directions: torch.Tensor | None = None):
    """The paper's operator R_fwd[u](x, s) = d_s u + <-x/2, grad u> + 1/2 Tr(C Hess u), batched.

    `u(x, s)` maps (B, t_p, d), (B,) to (B,) (a scalar value function) or to any (B, ...) (component-wise).
    Returns R of u's output shape, or a dict of the three terms with ``return_terms``. `directions`: each row's
    own trace directions (`trace_C_hessian`).
    """
    s = torch.as_tensor(s, dtype=x.dtype)
    s = (s.expand(x.shape[0]) if s.ndim == 0 else s).clone()
    if x.ndim != 3 or x.shape[1] != noise.t_p:
        raise ValueError(f"x must have shape (B, t_p={noise.t_p}, d), got {tuple(x.shape)}")
    x = x.detach()
    d_s = jvp(lambda ss: u(x, ss), (s,), (torch.ones_like(s),))[1]
    drift = jvp(lambda y: u(y, s), (x,), (-x / 2,))[1]
    S = lambda k: s.repeat(k)
    tr = trace_C_hessian(lambda y: u(y, S(y.shape[0] // x.shape[0])), x, noise, probes, n_probes, generator,
                         directions=directions)
    R = d_s + drift + 0.5 * tr
    if return_terms:
        return {"residual": R, "d_s": d_s, "drift": drift, "trace": tr}
    return R


def ou_linear_expectation(a: torch.Tensor, t_end: float) -> Callable:
    """u(x, s) = E[<a, X_t> | X_s = x] = e^{-(t-s)/2} <a, x> for the OU process (mean e^{-(t-s)/2} x)."""
    def u(x, s):
        return torch.exp(-(t_end - s) / 2) * (a.to(x.dtype) * x).sum((-2, -1))
    return u


def ou_quadratic_expectation(A: torch.Tensor, noise: GaussianNoise, t_end: float) -> Callable:
    """u(x, s) = E[X_t^T A X_t | X_s = x] = e^{-(t-s)} x^T A x + (1 - e^{-(t-s)}) Tr(A (C (x) I_d)).

    X_t | X_s = x ~ N(e^{-(t-s)/2} x, (1 - e^{-(t-s)}) C); A is (n, n) on the flattened (t_p, d) chunk,
    symmetrised.
    """
    A = 0.5 * (A + A.T)

    def u(x, s):
        B, n = x.shape[0], x[0].numel()
        d = x.shape[-1]
        Cf = torch.kron(noise.cov, torch.eye(d, dtype=torch.float64)).to(x.dtype)
        xf = x.reshape(B, n)
        quad = (xf @ A.to(x.dtype) * xf).sum(-1)
        e = torch.exp(-(t_end - s))
        return e * quad + (1 - e) * torch.trace(A.to(x.dtype) @ Cf)
    return u


# --------------------------------------------------------------------------------- reverse operator
def reverse_residual(eps_s: EpsS, x: torch.Tensor, s, noise: GaussianNoise, probes: str = "exact",
                     n_probes: int = 8, generator: torch.Generator | None = None, return_terms: bool = False,
                     chunk: int | None = None, directions: torch.Tensor | None = None):
    """R_rev[theta](x, s) = d_s h - <x/2 - eta/sqrt(1-e^{-s}), grad h> - 1/2 Tr(C Hess h), a (B, t_p, d) field.

    h = h_theta(x, s) = (x - sqrt(1-e^{-s}) eta_theta(x, s)) / e^{-s/2}; eta_theta = ``eps_s(x, s)`` with s (B,)
    float OU times (use `continuous_eps` for a step-indexed network). Zero for the exact denoiser. `directions`:
    each row's own trace directions (`trace_C_hessian`).
    """
    s = _check_xs(x, s, noise)
    x = x.detach()
    h = lambda y, ss: posterior_mean_from_eps(eps_s, y, ss)
    with torch.no_grad():
        eta = eps_s(x, s)
    v = x / 2 - eta / torch.sqrt(-torch.expm1(-s)).view(-1, 1, 1)  # reverse drift x/2 + C grad log p_s
    d_s = jvp(lambda ss: h(x, ss), (s,), (torch.ones_like(s),))[1]
    drift = jvp(lambda y: h(y, s), (x,), (v,))[1]
    tr = trace_C_hessian(lambda y: h(y, s.repeat(y.shape[0] // x.shape[0])), x, noise, probes, n_probes,
                         generator, chunk, directions=directions)
    R = d_s - drift - 0.5 * tr
    if return_terms:
        return {"residual": R, "d_s": d_s, "drift": drift, "trace": tr}
    return R


def kolmogorov_residual(eps_s: EpsS, x: torch.Tensor, s, noise: GaussianNoise, probes: str = "exact",
                        n_probes: int = 8, generator: torch.Generator | None = None,
                        chunk: int | None = None) -> torch.Tensor:
    """||R_rev[theta](x, s)||_H per sample, (B,): the consistency residual of a denoiser (see module docstring)."""
    return h_norm(reverse_residual(eps_s, x, s, noise, probes, n_probes, generator, chunk=chunk).detach())


# ---------------------------------------------------------------------------------- inter-step drift
def interstep_drift(x0_hat_chain: torch.Tensor, norm: str = "l2") -> torch.Tensor:
    """||x0_hat^(t) - x0_hat^(t+1)|| along a reverse chain (the quantity the paper's PushT residual figures plot).

    `x0_hat_chain` is (S, B, t_p, d) in sampling order (as returned by the samplers with ``return_chain``);
    returns (S-1, B). norm 'l2': Euclidean norm of the flattened chunk (the paper's ||.||_2); 'h': the H-norm.
    """
    if x0_hat_chain.ndim != 4 or x0_hat_chain.shape[0] < 2:
        raise ValueError(f"x0_hat_chain must be (S >= 2, B, t_p, d), got {tuple(x0_hat_chain.shape)}")
    diff = x0_hat_chain[1:] - x0_hat_chain[:-1]
    if norm == "l2":
        return diff.flatten(-2).norm(dim=-1)
    if norm == "h":
        S1, B = diff.shape[:2]
        return h_norm(diff.reshape(S1 * B, *diff.shape[2:])).reshape(S1, B)
    raise ValueError(f"norm must be 'l2' or 'h', got {norm!r}")
