"""Kolmogorov-residual diagnostics of a PushT diffusion policy along its own rollouts (claims P2-P7, P12, P16).

At every policy call of a rollout (env steps 0, n_a, 2 n_a, ...) we know the observation history the policy saw
and the actions the rollout then executed. From those we form the *executed chunk* x0 (t_p actions aligned as the
policy's chunk: x0[0] = a_{k-1}, x0[1] = a_k, ..., padded by repeating the first / last action, Diffusion
Policy's padding), normalize it with the policy's action normalizer, noise it to a few diffusion steps t with the
arm's own forward noise (x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eta) and evaluate there:

* ``rev``: ||R_rev[theta](x_t, s_t)||_H, the reverse-time Kolmogorov residual of the learned denoiser
  (`residual.reverse_residual`, docs/DESIGN.md, "The Kolmogorov residual"), zero for an exact denoiser of *some* data
  law with the arm's noise covariance C;
* ``rev_cm``: the same residual field measured in the precision-weighted norm ||L^{-1} R|| / sqrt(t_p d) (the
  Cameron-Martin-type norm of the arm's noise; L = I for white noise), the paper's "precision-weighted residual";
* ``fwd``: the paper's forward operator (its eq. kolmogorov_residual) applied to the posterior mean h_theta,
  ||R_fwd[h_theta]||_H (`residual.forward_residual`). Chapter 05 shows it is not zero even for exact denoisers,
  so it is reported as the paper's literal quantity, not as a consistency check.

The inter-step drift ||x0_hat^(k+1) - x0_hat^(k)|| along the reverse chain (the quantity the paper's PushT
figure plots) is recorded by the rollout itself (`pusht.policy.PolicyWithInfo`). Also here: `auroc` for "does a
rollout's mean residual predict its failure" (P12).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from scipy.stats import rankdata

from ..diffusion import q_sample
from ..residual import (
    continuous_eps,
    forward_residual,
    h_norm,
    posterior_mean_from_eps,
    reverse_residual,
    trace_directions,
)
from .env import PushTEnv
from .observations import FrameHistory, as_observations, cat_observations


def call_steps(length: int, action_horizon: int) -> np.ndarray:
    """Env steps at which the policy was called in a rollout of `length` steps: 0, n_a, 2 n_a, ... < length."""
    if action_horizon < 1:
        raise ValueError(f"action_horizon must be >= 1, got {action_horizon}")
    return np.arange(0, max(int(length), 1), int(action_horizon))


def call_inputs(states: np.ndarray, actions: np.ndarray, length: int, obs_horizon: int = 2,
                pred_horizon: int = 16, action_horizon: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steps (M,), observation histories (M, obs_horizon, 5), executed chunks (M, pred_horizon, 2)) of a rollout.

    `states` (length + 1, 5) are the observations (states[0] the initial one), `actions` (length, 2) the executed
    actions (`pusht.evaluate.run_episode` with ``record_states=True``). The history of the call at step k is
    states[k - obs_horizon + 1 .. k] (the first state repeated before the start); the chunk is actions
    a_{k - obs_horizon + 1} .. a_{k - obs_horizon + pred_horizon}, edge-padded.
    """
    if int(length) < 1:
        raise ValueError(f"length={length} must be >= 1 (a rollout of at least one step)")
    states, actions = np.asarray(states, float), np.asarray(actions, float)
    if states.ndim != 2 or actions.ndim != 2 or len(actions) < 1:
        raise ValueError(f"states must be (T+1, 5) and actions (T >= 1, 2), got {states.shape}, {actions.shape}")
    if not (len(states) == len(actions) + 1 and len(actions) >= length):
        raise ValueError(f"need len(states) = len(actions) + 1 >= length + 1; got {len(states)}, {len(actions)}, "
                         f"length {length}")
    ks = call_steps(length, action_horizon)
    lo = obs_horizon - 1
    hist = np.stack([states[np.clip(np.arange(k - lo, k + 1), 0, None)] for k in ks])
    idx = np.clip(np.arange(pred_horizon)[None, :] + ks[:, None] - lo, 0, length - 1)
    return ks, hist, actions[idx]


REPLAY_ATOL = 1e-3  # px: a replayed state against the recorded one (stored as float32, ~3e-5 px at 500 px)


def call_frames(episode: dict, obs_horizon: int = 2, action_horizon: int = 8) -> FrameHistory:
    """The image histories (raw `FrameHistory`, one per policy call) an image policy saw along a recorded rollout.

    Frames are not stored with a rollout (0.7 GB for 50 episodes of 400 steps); they are made again by replaying
    it: the start state of ``episode["seed"]`` (``episode.get("seed_convention", "dp")``) and the executed actions
    (float32 network outputs, so stored without loss), in the project's environment, whose physics is
    deterministic. The replayed states must match ``episode["states"]`` within `REPLAY_ATOL`, else ValueError.
    """
    L = int(episode["length"])
    states, actions = np.asarray(episode["states"], float), np.asarray(episode["actions"], float)
    env = PushTEnv(obs_type="pixels_agent_pos")
    obs, _ = env.reset(seed=int(episode["seed"]), options={"seed_convention": episode.get("seed_convention", "dp")})
    pix, pos = [obs["pixels"]], [obs["agent_pos"]]
    for k in range(L):
        gap = float(np.max(np.abs(env.state()[:4] - states[k, :4])))
        if gap > REPLAY_ATOL:
            raise ValueError(f"episode of seed {int(episode['seed'])} replays to another state at step {k}: {gap:.3g} "
                             f"px from the recorded one (tolerance {REPLAY_ATOL:g})")
        obs, *_ = env.step(actions[k])
        pix.append(obs["pixels"])
        pos.append(obs["agent_pos"])
    ks = call_steps(L, action_horizon)
    lo = obs_horizon - 1
    idx = np.stack([np.clip(np.arange(k - lo, k + 1), 0, None) for k in ks])
    return FrameHistory(torch.from_numpy(np.stack(pix)[idx]).permute(0, 1, 4, 2, 3),
                        torch.from_numpy(np.stack(pos)[idx].astype(np.float32)))


def _call_histories(policy, episode: dict, oh: int, ah: int):
    """(steps, histories, chunks) of a rollout's calls: states for a state policy, replayed frames for an image one."""
    ks, hist, chunks = call_inputs(episode["states"], episode["actions"], int(episode["length"]), oh,
                                   policy.spec.pred_horizon, ah)
    return ks, (call_frames(episode, oh, ah) if policy.image else hist), chunks


def residuals_at(policy, obs: np.ndarray, chunks: np.ndarray, steps: Sequence[int] = (10, 50), probes: int = 4,
                 seed: int = 0, batch: int = 64, forward: bool = True) -> dict[str, np.ndarray]:
    """Residuals of `policy`'s denoiser at the noised executed chunks: dict of (M, len(steps)) arrays.

    Keys 'rev', 'rev_cm' and (with `forward`) 'fwd' (see the module docstring). `obs` (M, obs_horizon, 5) and
    `chunks` (M, t_p, 2) are in env units; `steps` are diffusion steps in [0, num_train_timesteps); the noise and
    the Hutchinson probes (`probes` colored Gaussian probes; 0 = the exact trace) are drawn from `seed`: per step,
    the noise of all M chunks, then one set of probes shared by every chunk, so the result does not depend on
    `batch` (the chunks per network call).
    """
    return residuals_of_episodes(policy, [(obs, chunks, seed)], steps, probes, forward, rows_per_call=batch)[0]


def residuals_of_episodes(policy, items: Sequence[tuple], steps: Sequence[int] = (10, 50), probes: int = 4,
                          forward: bool = True, rows_per_call: int = 64) -> list[dict[str, np.ndarray]]:
    """`residuals_at` of several episodes at once: `items` are (obs, chunks, seed) of each, the result one dict per
    item. Each episode's noise and probes come from its own generator exactly as `residuals_at` draws them; the
    chunks of all episodes then go through the network together, `rows_per_call` at a time, each row with its
    episode's probes (`residual.trace_C_hessian`'s per-row directions). Several episodes per call cost less per
    chunk than one (`benchmarks/pusht_residual_batch.py`); the values agree with one episode per call up to the
    rounding of the network at another batch size.
    """
    sch, noise = policy.schedule, policy.noise
    T = len(sch.s)
    steps = [int(t) for t in steps]
    if not steps or any(not 0 <= t < T for t in steps):
        raise ValueError(f"steps must be diffusion steps in [0, {T}), got {steps}")
    if probes < 0:
        raise ValueError(f"probes must be >= 0 (0 = exact trace), got {probes}")
    kind, n_pr = ("exact", 8) if probes == 0 else ("gaussian", int(probes))
    obs_t, xts, z_rev, z_fwd, sizes = [], {t: [] for t in steps}, {t: [] for t in steps}, {t: [] for t in steps}, []
    for obs, chunks, seed in items:  # every random draw of one episode, in residuals_at's order
        o = policy.normalized_observations(as_observations(obs))
        x0 = policy.action_normalizer.normalize(torch.as_tensor(np.asarray(chunks), dtype=torch.float32))
        M, d = len(x0), x0.shape[-1]
        gen = torch.Generator().manual_seed(int(seed))
        for t in steps:
            xt, _ = q_sample(x0, torch.full((M,), t), noise, sch, generator=gen)
            xts[t].append(xt)
            for zs in (z_rev, z_fwd) if forward else (z_rev,):  # reverse_residual's probes, then forward_residual's
                zs[t].append(trace_directions(noise, d, kind, n_pr, gen, xt.dtype)[:, None].expand(-1, M, -1, -1))
        obs_t.append(o)
        sizes.append(M)
    eps, cond = policy.conditioned_eps(cat_observations(obs_t))  # an image policy's frames encoded once
    keys = ("rev", "rev_cm", "fwd") if forward else ("rev", "rev_cm")
    out = {k: np.zeros((len(cond), len(steps))) for k in keys}
    was = policy.training
    policy.eval()
    try:
        for j, t in enumerate(steps):
            xt, zr = torch.cat(xts[t]), torch.cat(z_rev[t], dim=1)
            zf = torch.cat(z_fwd[t], dim=1) if forward else None
            for i in range(0, len(xt), int(rows_per_call)):
                sl = slice(i, i + int(rows_per_call))
                eps_s = continuous_eps(eps, sch, cond=cond[sl])
                s = sch.s[t].float().expand(xt[sl].shape[0])
                R = reverse_residual(eps_s, xt[sl], s, noise, probes=kind, n_probes=n_pr,
                                     directions=zr[:, sl]).detach()
                out["rev"][sl, j] = h_norm(R).numpy()
                w = noise.whiten(R)
                out["rev_cm"][sl, j] = torch.sqrt((w ** 2).mean((-2, -1))).numpy()
                if forward:
                    h = lambda y, ss: posterior_mean_from_eps(eps_s, y, ss)  # noqa: B023 - used in this pass
                    F = forward_residual(h, xt[sl], s, noise, probes=kind, n_probes=n_pr,
                                         directions=zf[:, sl]).detach()
                    out["fwd"][sl, j] = h_norm(F).numpy()
    finally:
        policy.train(was)
    ends = np.cumsum([0, *sizes])
    return [{k: v[a:b] for k, v in out.items()} for a, b in zip(ends[:-1], ends[1:])]


def episode_residuals(policy, episode: dict, steps: Sequence[int] = (10, 50), probes: int = 4, seed: int = 0,
                      obs_horizon: int | None = None, action_horizon: int | None = None,
                      forward: bool = True) -> dict[str, np.ndarray]:
    """`residuals_at` for every policy call of one recorded rollout (a `run_episode` result with states/actions).

    Returns the call steps ('k', (M,)) and the residual arrays (M, len(steps)).
    """
    spec = policy.spec
    oh = spec.obs_horizon if obs_horizon is None else obs_horizon
    ah = spec.action_horizon if action_horizon is None else action_horizon
    ks, hist, chunks = _call_histories(policy, episode, oh, ah)
    out = residuals_at(policy, hist, chunks, steps, probes, seed, forward=forward)
    out["k"] = ks
    return out


def episodes_residuals(policy, episodes: Sequence[dict], seeds: Sequence[int], steps: Sequence[int] = (10, 50),
                       probes: int = 4, forward: bool = True, rows_per_call: int = 304) -> list[dict[str, np.ndarray]]:
    """`episode_residuals` of several recorded rollouts, episode i with seed ``seeds[i]``, their chunks sharing
    network calls (`residuals_of_episodes`, `rows_per_call` chunks per call: eight 300-step episodes)."""
    if len(seeds) != len(episodes):
        raise ValueError(f"need one seed per episode, got {len(seeds)} seeds for {len(episodes)} episodes")
    spec = policy.spec
    calls = [_call_histories(policy, e, spec.obs_horizon, spec.action_horizon) for e in episodes]
    out = residuals_of_episodes(policy, [(hist, chunks, s) for (_, hist, chunks), s in zip(calls, seeds)], steps,
                                probes, forward, rows_per_call)
    for r, (ks, _, _) in zip(out, calls):
        r["k"] = ks
    return out


def auroc(scores: Sequence[float], labels: Sequence[bool]) -> float:
    """Area under the ROC curve of `scores` for the positive `labels` (P(score_pos > score_neg), ties 1/2).

    NaN when one class is empty. Computed from ranks (Mann-Whitney U), O(n log n). A NaN score is refused (it
    would sort arbitrarily and bias the area).
    """
    s = np.asarray(scores, float)
    y = np.asarray(labels, bool)
    if s.shape != y.shape or s.ndim != 1:
        raise ValueError(f"scores and labels must be 1-D of equal length, got {s.shape}, {y.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError(f"scores must be finite; {int((~np.isfinite(s)).sum())} of {len(s)} are NaN or infinite")
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return float("nan")
    ranks = rankdata(s)  # 1-based, ties share their average rank
    return float((ranks[y].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))
