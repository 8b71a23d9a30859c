"""Tests of the PushT rollout diagnostics: AUROC, the policy-call alignment of a rollout, and the residuals.

Independent truths: the brute-force pair count for the AUROC; the histories and chunks a recording policy actually
received / returned in a real `run_episode`; an exact denoiser of a known Gaussian data law (reverse residual 0,
the paper's forward residual in closed form); the exact trace against a many-probe Hutchinson mean.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bkediff_minimal.pusht.diagnostics import auroc, call_inputs, call_steps, episode_residuals, residuals_at
from bkediff_minimal.pusht.evaluate import run_episode
from bkediff_minimal.pusht.policy import DiffusionPolicy
from bkediff_minimal.pusht.train import PolicyTrainConfig
from bkediff_minimal.residual import h_norm


# ------------------------------------------------------------------------------------------ auroc
def _auroc_pairs(s, y):
    pos, neg = s[y], s[~y]
    gt = (pos[:, None] > neg[None, :]).sum()
    eq = (pos[:, None] == neg[None, :]).sum()
    return (gt + 0.5 * eq) / (len(pos) * len(neg))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_auroc_equals_brute_force_pair_count_with_ties(seed):
    rng = np.random.default_rng(seed)
    n = 57
    s = rng.integers(0, 6, n).astype(float)  # few distinct values: many ties, within and across classes
    y = rng.random(n) < 0.4
    assert auroc(s, y) == pytest.approx(_auroc_pairs(s, y), abs=1e-12)
    s2 = rng.normal(size=n)  # continuous scores
    assert auroc(s2, y) == pytest.approx(_auroc_pairs(s2, y), abs=1e-12)


def test_auroc_separated_constant_and_degenerate():
    y = np.array([0, 0, 0, 1, 1], bool)
    assert auroc([0.1, 0.2, 0.3, 0.8, 0.9], y) == 1.0
    assert auroc([0.8, 0.9, 0.7, 0.1, 0.2], y) == 0.0
    assert auroc([1.0] * 5, y) == 0.5  # all tied
    assert np.isnan(auroc([0.1, 0.2, 0.3], [True, True, True]))
    assert np.isnan(auroc([0.1, 0.2, 0.3], [False, False, False]))
    with pytest.raises(ValueError, match="scores and labels"):
        auroc([0.1, 0.2, 0.3], [True, False])
    with pytest.raises(ValueError, match="scores and labels"):
        auroc(np.zeros((2, 2)), np.zeros((2, 2), bool))


# ------------------------------------------------------------------------------------------ call alignment
class RecordingPolicy:
    """Deterministic policy that records the history of each call and returns a distinct (8, 2) chunk."""

    def __init__(self, n=8):
        self.n = n
        self.histories, self.chunks = [], []

    def reset(self, seed=None):
        self.histories, self.chunks = [], []

    def __call__(self, history):
        self.histories.append(np.array(history, float))
        c = len(self.chunks)
        j = np.arange(self.n)
        chunk = np.stack([200 + 10 * c + 3 * j, 300 - 7 * c + 2 * j], -1).astype(float)
        self.chunks.append(chunk)
        return chunk


@pytest.mark.parametrize("obs_horizon", [2, 3])
def test_call_inputs_match_what_the_policy_saw_and_executed(obs_horizon):
    pred_horizon, ah = 16, 8
    pol = RecordingPolicy(ah)
    ep = run_episode(pol, seed=100_000, max_steps=30, obs_horizon=obs_horizon, action_horizon=ah,
                     record_states=True)
    L = ep["length"]
    assert L == 30 and not ep["success"]
    ks, hist, chunks = call_inputs(ep["states"], ep["actions"], L, obs_horizon, pred_horizon, ah)
    np.testing.assert_array_equal(ks, [0, 8, 16, 24])
    np.testing.assert_array_equal(call_steps(L, ah), ks)
    assert len(pol.histories) == len(ks) == 4
    assert hist.shape == (4, obs_horizon, 5) and chunks.shape == (4, pred_horizon, 2)
    for c, k in enumerate(ks):
        np.testing.assert_array_equal(hist[c], pol.histories[c])
        n_exec = min(ah, L - k)  # the last call executes only 6 of its 8 actions
        lo = obs_horizon - 1
        got = chunks[c, lo: lo + ah]
        np.testing.assert_array_equal(got[:n_exec], pol.chunks[c][:n_exec])
        np.testing.assert_array_equal(got[n_exec:], np.repeat(pol.chunks[c][n_exec - 1:n_exec], ah - n_exec, 0))
    # edge padding at the start: the chunk of call 0 begins with a_0 repeated obs_horizon - 1 times
    np.testing.assert_array_equal(chunks[0, :obs_horizon], np.repeat(ep["actions"][:1], obs_horizon, 0))
    np.testing.assert_array_equal(chunks[0, 0], pol.chunks[0][0])
    # and at the end: everything after the last executed action a_{L-1} repeats it
    np.testing.assert_array_equal(chunks[-1, -1], ep["actions"][-1])


def test_call_inputs_bad_input():
    states, actions = np.zeros((11, 5)), np.zeros((10, 2))
    with pytest.raises(ValueError, match="len"):
        call_inputs(states[:-1], actions, 10)
    with pytest.raises(ValueError, match="len"):
        call_inputs(states, actions, 11)
    with pytest.raises(ValueError, match="action_horizon"):
        call_inputs(states, actions, 10, action_horizon=0)
    with pytest.raises(ValueError, match="action_horizon"):
        call_steps(10, 0)
    with pytest.raises(ValueError, match="states"):
        call_inputs(np.zeros(11), actions, 10)
    for length in (0, -3):
        with pytest.raises(ValueError, match="length"):
            call_inputs(states, actions, length)


def test_auroc_refuses_nan_scores():
    with pytest.raises(ValueError, match="finite"):
        auroc([0.1, float("nan"), 0.3], [True, False, True])


# ------------------------------------------------------------------------------------------ residuals
def _policy(arm="white-mse", seed=0):
    torch.manual_seed(seed)
    spec = PolicyTrainConfig.for_profile("ci", arm=arm).policy_spec()
    rng = np.random.default_rng(0)  # normalizer ranges covering the workspace
    states = np.c_[rng.uniform(0, 512, (64, 4)), rng.uniform(0, 2 * np.pi, 64)]
    return DiffusionPolicy(spec).fit_normalizers(states, rng.uniform(0, 512, (64, 2)))


def _inputs(M=5, seed=0):
    rng = np.random.default_rng(seed)
    obs = np.c_[rng.uniform(50, 450, (M, 2, 4)).reshape(M * 2, 4), rng.uniform(0, 6, M * 2)].reshape(M, 2, 5)
    chunks = rng.uniform(50, 450, (M, 16, 2))
    return obs, chunks


@pytest.mark.parametrize("arm", ["white-mse", "colored-cm"])
def test_residuals_shapes_finite_reproducible(arm):
    pol = _policy(arm)
    obs, chunks = _inputs(M=2)
    a = residuals_at(pol, obs, chunks, steps=(5, 50), probes=2, seed=3)
    b = residuals_at(pol, obs, chunks, steps=(5, 50), probes=2, seed=3)
    c = residuals_at(pol, obs, chunks, steps=(5, 50), probes=2, seed=4, forward=False)
    assert set(a) == {"rev", "rev_cm", "fwd"} and set(c) == {"rev", "rev_cm"}
    for k in a:
        assert a[k].shape == (2, 2)
        assert np.all(np.isfinite(a[k])) and np.all(a[k] >= 0) and np.any(a[k] > 0)
        np.testing.assert_array_equal(a[k], b[k])
    for k in c:  # another seed: another draw of x_t and of the probes
        assert not np.array_equal(a[k], c[k])
    assert pol.training  # the train/eval mode is restored


def test_residuals_independent_of_batching_with_exact_trace():
    pol = _policy("colored-cm")
    obs, chunks = _inputs(M=5)
    a = residuals_at(pol, obs, chunks, steps=(20,), probes=0, seed=1, batch=64, forward=False)
    b = residuals_at(pol, obs, chunks, steps=(20,), probes=0, seed=1, batch=2, forward=False)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-5)


@pytest.mark.parametrize("forward", [False, True])
def test_residuals_with_probes_independent_of_batching(forward):
    pol = _policy("colored-cm")
    obs, chunks = _inputs(M=5)
    a = residuals_at(pol, obs, chunks, steps=(20, 60), probes=3, seed=1, batch=64, forward=forward)
    b = residuals_at(pol, obs, chunks, steps=(20, 60), probes=3, seed=1, batch=2, forward=forward)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-5)


@pytest.mark.parametrize("probes", [0, 3])
def test_episodes_sharing_network_calls_get_the_residuals_of_one_episode_per_call(probes):
    """Several episodes in one call (rows of one call span episodes, each row with its episode's own noise and
    probes) give each episode what it gets alone, up to the network's rounding at another batch size."""
    from bkediff_minimal.pusht.diagnostics import residuals_of_episodes

    pol = _policy("colored-cm")
    items = [(*_inputs(M=m, seed=i), 10 + i) for i, m in enumerate((5, 3, 4))]
    alone = [residuals_at(pol, o, c, steps=(20, 60), probes=probes, seed=s) for o, c, s in items]
    for rows in (64, 4):  # every episode in one call; calls that cut through episodes
        together = residuals_of_episodes(pol, items, steps=(20, 60), probes=probes, rows_per_call=rows)
        assert len(together) == len(items)
        for a, b in zip(alone, together):
            assert set(a) == set(b)
            for k in a:
                np.testing.assert_allclose(b[k], a[k], rtol=1e-4, atol=1e-6)
    assert not np.allclose(alone[0]["rev"][:3], alone[1]["rev"])  # the episodes differ: the check has teeth


def test_episodes_residuals_of_rollouts_match_episode_residuals():
    from bkediff_minimal.pusht.diagnostics import episodes_residuals

    pol = _policy("white-mse")
    eps = [run_episode(pol, seed=100_000 + i, max_steps=24, record_states=True) for i in range(2)]
    together = episodes_residuals(pol, eps, [7, 8], steps=(20,), probes=2)
    for e, s, b in zip(eps, [7, 8], together):
        a = episode_residuals(pol, e, steps=(20,), probes=2, seed=s)
        np.testing.assert_array_equal(a["k"], b["k"])
        for k in ("rev", "rev_cm", "fwd"):
            np.testing.assert_allclose(b[k], a[k], rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="one seed per episode"):
        episodes_residuals(pol, eps, [7])


def test_residuals_bad_steps_and_probes():
    pol = _policy()
    obs, chunks = _inputs(M=2)
    for steps in [(100,), (-1,), ()]:
        with pytest.raises(ValueError, match="steps"):
            residuals_at(pol, obs, chunks, steps=steps)
    with pytest.raises(ValueError, match="probes"):
        residuals_at(pol, obs, chunks, steps=(5,), probes=-1)


def _step_to_s(sch):
    """Inverse of `NoiseSchedule.step_of_s` (piecewise linear, differentiable in t)."""
    table = sch.s.float()

    def s_of_t(t):
        # the segment step_of_s chose: s is a table value s_k there, mapped to t = k exactly (segment k-1)
        i = torch.clamp(t.detach().ceil().long() - 1, 0, len(table) - 2)
        return table[i] + (t - i.to(t.dtype)) * (table[i + 1] - table[i])
    return s_of_t


@pytest.mark.parametrize("arm", ["white-mse", "colored-cm"])
def test_exact_gaussian_denoiser_has_zero_reverse_residual_and_closed_form_forward(arm):
    # data law X0 ~ N(m, sig2 C) in the normalized space: the posterior mean is linear,
    # h(x, s) = m + a(s) (x - e^{-s/2} m), a(s) = e^{-s/2} sig2 / (e^{-s} sig2 + 1 - e^{-s}), eta from Tweedie
    pol = _policy(arm)
    sch = pol.schedule
    s_of_t = _step_to_s(sch)
    m = torch.linspace(-0.5, 0.5, 16)[:, None] * torch.tensor([1.0, -0.7])
    sig2 = 0.3
    a_of = lambda s: torch.exp(-s / 2) * sig2 / (torch.exp(-s) * sig2 + 1 - torch.exp(-s))
    seen = []

    def eps(x, t, cond):
        if not seen:
            seen.append((x.clone(), cond.clone()))
        s = s_of_t(t).view(-1, 1, 1)
        h = m + a_of(s) * (x - torch.exp(-s / 2) * m)
        return (x - torch.exp(-s / 2) * h) / torch.sqrt(1 - torch.exp(-s))

    pol.eps = eps
    obs, chunks = _inputs(M=4)
    t = 30
    out = residuals_at(pol, obs, chunks, steps=(t,), probes=0, seed=0)
    assert np.all(out["rev"] < 1e-4) and np.all(out["rev_cm"] < 1e-3)
    # the network saw the noised, normalized executed chunk and the normalized history
    x, cond = seen[0]
    np.testing.assert_allclose(cond.numpy(), pol.obs_normalizer.normalize(torch.as_tensor(obs).float()).numpy(),
                               rtol=1e-6)
    x0 = pol.action_normalizer.normalize(torch.as_tensor(chunks).float())
    ab = float(sch.alphas_cumprod[t])
    eta = pol.noise.whiten((x - ab ** 0.5 * x0) / (1 - ab) ** 0.5)  # white N(0, 1) if x was q_sample'd
    assert abs(float(eta.mean())) < 0.3 and 0.7 < float(eta.std()) < 1.3
    # the paper's forward operator on h: d_s h - <x/2, grad h> (Hess h = 0) = a'(s)(x - e^{-s/2} m)
    #   + a(s) e^{-s/2} m / 2 - a(s) x / 2, in closed form
    s = sch.s[t].float()
    sv = s.clone().requires_grad_(True)
    (da,) = torch.autograd.grad(a_of(sv), sv)
    a = a_of(s)
    R = da * (x - torch.exp(-s / 2) * m) + a * torch.exp(-s / 2) * m / 2 - a * x / 2
    np.testing.assert_allclose(out["fwd"][:, 0], h_norm(R).numpy(), rtol=1e-4)
    assert np.all(out["fwd"] > 1e-2)  # not zero for an exact denoiser (chapter 05)


def _quadratic_denoiser_residual(x, s, c, noise):
    """Closed form of R_rev for eta(x, s) = c x^2 (entry-wise), h = (x - sigma c x^2) e^{s/2}, sigma = sqrt(1-e^-s).

    d_s h = e^{s/2} x / 2 - e^s / (2 sqrt(e^s - 1)) c x^2; grad h is diagonal, (1 - 2 sigma c x) e^{s/2}, taken
    along v = x/2 - c x^2 / sigma; entry (i, j) of h depends on x_ij only, so Tr(C Hess h_ij) = C_ii (-2 sigma c
    e^{s/2}).
    """
    sig, e = math.sqrt(1 - math.exp(-s)), math.exp(s / 2)
    C_ii = torch.diagonal(noise.L64 @ noise.L64.T).float()[:, None]
    d_s = e * x / 2 - math.exp(s) / (2 * math.sqrt(math.exp(s) - 1)) * c * x**2
    drift = (1 - 2 * sig * c * x) * e * (x / 2 - c * x**2 / sig)
    trace = C_ii * (-2 * sig * c * e)
    return d_s - drift - 0.5 * trace, 0.5 * trace


@pytest.mark.parametrize("arm", ["white-mse", "colored-cm"])
def test_quadratic_denoiser_closed_form_exact_and_hutchinson(arm):
    pol = _policy(arm)
    c = 0.2
    seen = []

    def eps(x, t, cond):
        if not seen:
            seen.append(x.clone())
        return c * x**2

    pol.eps = eps
    obs, chunks = _inputs(M=4)
    t = 40
    ex = residuals_at(pol, obs, chunks, steps=(t,), probes=0, seed=7, forward=False)
    # one step, one batch: the Hutchinson call draws the same x_t first from the same seed, then its probes
    hu = residuals_at(pol, obs, chunks, steps=(t,), probes=3000, seed=7, forward=False)
    R, half_trace = _quadratic_denoiser_residual(seen[0], float(pol.schedule.s[t]), c, pol.noise)
    np.testing.assert_allclose(ex["rev"][:, 0], h_norm(R).numpy(), rtol=1e-4)
    rev_cm = torch.sqrt((pol.noise.whiten(R) ** 2).mean((-2, -1))).numpy()
    np.testing.assert_allclose(ex["rev_cm"][:, 0], rev_cm, rtol=1e-4)
    # the trace term matters here (without it the norm moves by 9-45%), and the probe mean finds it
    assert np.all(np.abs(h_norm(R + half_trace).numpy() / h_norm(R).numpy() - 1) > 0.05)
    np.testing.assert_allclose(hu["rev"], ex["rev"], rtol=0.02)
    np.testing.assert_allclose(hu["rev_cm"], ex["rev_cm"], rtol=0.02)


def test_episode_residuals_on_a_recorded_rollout():
    pol = _policy("white-mse")
    pol.reset(seed=0)
    ep = run_episode(pol, seed=100_001, max_steps=20, record_states=True)
    out = episode_residuals(pol, ep, steps=(10, 60), probes=1, seed=0)
    ks = call_steps(ep["length"], pol.spec.action_horizon)
    np.testing.assert_array_equal(out["k"], ks)
    for k in ("rev", "rev_cm", "fwd"):
        assert out[k].shape == (len(ks), 2) and np.all(np.isfinite(out[k])) and np.all(out[k] >= 0)
    again = episode_residuals(pol, ep, steps=(10, 60), probes=1, seed=0)
    np.testing.assert_array_equal(out["rev"], again["rev"])
    with pytest.raises(ValueError, match="steps"):
        episode_residuals(pol, ep, steps=[])
