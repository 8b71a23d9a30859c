"""The state-based PushT diffusion policy (Diffusion Policy's low-dimensional recipe, Chi et al. 2023).

Pipeline, as Diffusion Policy's state notebook and ``train_diffusion_unet_lowdim_workspace``:

* data: episodes of states s_k = [agent_x, agent_y, block_x, block_y, block_angle] and commanded actions a_k (agent
  targets in [0, 512]^2). A training pair is a window of ``pred_horizon`` = 16 consecutive steps: the observation
  history is the first ``obs_horizon`` = 2 states of the window and the target is the whole 16-step action chunk.
  Windows may start up to ``obs_horizon - 1`` steps before an episode and end ``action_horizon - 1`` steps after
  it; the missing steps are filled by repeating the first / last step (DP's ``SequenceSampler`` padding,
  `window_indices`).
* normalization: every observation and action dimension is mapped min-max to [-1, 1] with ranges fitted on the
  training episodes (`MinMaxNormalizer`, DP's ``LinearNormalizer(mode='limits')``).
* model: a `ConditionalUnet1D` predicts the noise of the 16 x 2 normalized action chunk, conditioned (FiLM) on the
  flattened 2 x 5 normalized observation history (global_cond_dim 10).
* arms of the paper: the forward noise is white (standard DDPM) or Matérn-3/2 colored over the 16-step chunk
  (l = 0.3, sigma^2 = 1, substitution I), the loss MSE, Cameron-Martin or mixed (substitution II; chosen in
  `train`), and the reverse sampler draws the same noise as the forward process (substitution III).
* inference: DDPM over the 100 training steps (default) or DDIM with fewer steps, x0_hat clipped to [-1, 1] as DP's
  ``clip_sample=True``; the chunk is unnormalized and actions ``[obs_horizon - 1, obs_horizon - 1 + action_horizon)``
  are executed (the action aligned with the latest observation and the next 7), as DP does.

A policy is saved as one flat state dict of tensors (network weights, normalizer ranges and the config as a UTF-8
JSON byte tensor), so `DiffusionPolicy.load` reads it with ``torch.load(weights_only=True)`` through
`bkediff_minimal.experiments.load_state_dict`, which raises a clear error on a shape mismatch.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from ..diffusion import NoiseSchedule, ddim_sample, ddpm_sample
from ..errors import UserError, check_finite_array
from ..experiments.artifacts import load_state_dict, read_state_file, save_state_dict
from ..nets import ConditionalUnet1D
from ..noise import ColoredNoise, GaussianNoise, WhiteNoise
from ..training import LossFn, denoising_loss

OBS_DIM = 5  # [agent_x, agent_y, block_x, block_y, block_angle]
ACTION_DIM = 2  # commanded agent position
ACTION_LOW, ACTION_HIGH = 0.0, 512.0  # the workspace (PushT's action space)
OBS_LIMIT = 1.0e6  # |observation| beyond this (px; the arena is 512 wide) is refused: no PushT state is there

NOISE_KINDS = ("white", "colored")
SAMPLERS = ("ddpm", "ddim")
PREDICTIONS = ("eta", "xi")  # what the network outputs: the (colored) noise itself, or its white draw


# ------------------------------------------------------------------------------------------ normalizer
class MinMaxNormalizer(nn.Module):
    """Per-dimension affine map of [min, max] onto [-1, 1] (Diffusion Policy's ``LinearNormalizer``, 'limits').

    A dimension whose range is below `range_eps` (constant in the data) is only centred: scale 1 there, as DP
    does, so it never divides by ~0. Ranges are buffers, so they travel with the policy's state dict.
    """

    def __init__(self, dim: int, range_eps: float = 1e-4):
        super().__init__()
        self.dim, self.range_eps = int(dim), float(range_eps)
        self.register_buffer("lo", torch.full((self.dim,), -1.0, dtype=torch.float32))
        self.register_buffer("hi", torch.full((self.dim,), 1.0, dtype=torch.float32))

    def fit(self, data) -> "MinMaxNormalizer":
        x = torch.as_tensor(np.asarray(data), dtype=torch.float64).reshape(-1, self.dim)
        if x.shape[0] == 0:
            raise ValueError("cannot fit a normalizer on an empty array")
        if not torch.isfinite(x).all():
            raise ValueError("data for the normalizer contains NaN or inf")
        self.lo.copy_(x.min(0).values.float())
        self.hi.copy_(x.max(0).values.float())
        return self

    def _scale_offset(self):
        rng = self.hi - self.lo
        ok = rng >= self.range_eps
        scale = torch.where(ok, 2.0 / torch.where(ok, rng, torch.ones_like(rng)), torch.ones_like(rng))
        offset = torch.where(ok, -1.0 - scale * self.lo, -(self.hi + self.lo) / 2)
        return scale, offset

    def normalize(self, x):
        x = torch.as_tensor(x, dtype=torch.float32)
        if x.shape[-1] != self.dim:
            raise ValueError(f"last axis must have size {self.dim}, got shape {tuple(x.shape)}")
        scale, offset = self._scale_offset()
        return x * scale + offset

    def unnormalize(self, y):
        y = torch.as_tensor(y, dtype=torch.float32)
        if y.shape[-1] != self.dim:
            raise ValueError(f"last axis must have size {self.dim}, got shape {tuple(y.shape)}")
        scale, offset = self._scale_offset()
        return (y - offset) / scale


# --------------------------------------------------------------------------------------------- windows
def window_indices(episode_ends, sequence_length: int, pad_before: int = 0, pad_after: int = 0) -> np.ndarray:
    """Diffusion Policy's ``create_sample_indices``: one row per training window.

    For an episode of length L occupying buffer rows [s, s + L), windows start at idx = -pad_before ..
    L - sequence_length + pad_after (relative to the episode). Each row is (buffer_start, buffer_end,
    sample_start, sample_end): rows buffer_start:buffer_end of the data fill positions sample_start:sample_end of
    the window, and positions before / after are the first / last copied step repeated (`gather_windows`).
    """
    ends = np.asarray(episode_ends, dtype=np.int64)
    if ends.ndim != 1 or len(ends) == 0 or np.any(np.diff(np.concatenate([[0], ends])) <= 0):
        raise ValueError(f"episode_ends must be a non-empty, strictly increasing 1-D array of ends, got {ends!r}")
    if sequence_length < 1 or pad_before < 0 or pad_after < 0:
        raise ValueError(f"need sequence_length >= 1 and pads >= 0, got {sequence_length}, {pad_before}, {pad_after}")
    rows = []
    for i, end in enumerate(ends):
        start = 0 if i == 0 else int(ends[i - 1])
        L = int(end) - start
        for idx in range(-pad_before, L - sequence_length + pad_after + 1):
            b0 = max(idx, 0) + start
            b1 = min(idx + sequence_length, L) + start
            s0 = b0 - (idx + start)
            s1 = sequence_length - ((idx + sequence_length + start) - b1)
            rows.append((b0, b1, s0, s1))
    return np.asarray(rows, dtype=np.int64).reshape(-1, 4)


def gather_windows(data, indices: np.ndarray, sequence_length: int) -> np.ndarray:
    """Windows (n, sequence_length, D) of `data` (N, D) for `indices` from `window_indices`, edge-padded."""
    data = np.asarray(data)
    out = np.empty((len(indices), sequence_length) + data.shape[1:], dtype=data.dtype)
    for k, (b0, b1, s0, s1) in enumerate(indices):
        seg = data[b0:b1]
        out[k, s0:s1] = seg
        out[k, :s0] = seg[0]
        out[k, s1:] = seg[-1]
    return out


class PushTWindowDataset:
    """All (observation history, action chunk) training pairs of a set of episodes, as tensors in memory.

    Parameters
    ----------
    states (N, 5), actions (N, 2), episode_ends (E,): the demonstration buffer (DP's replay-buffer layout).
    episodes : which episodes to use (indices into episode_ends; default all), e.g. a train / validation split.
    obs_horizon, pred_horizon, action_horizon : 2, 16, 8 as in Diffusion Policy; windows are padded by
        obs_horizon - 1 before and action_horizon - 1 after each episode.

    ``obs`` is (n, obs_horizon, 5) and ``action`` (n, pred_horizon, 2), in env units; `normalized(obs_norm,
    act_norm)` returns the same pairs mapped to [-1, 1].
    """

    def __init__(self, states, actions, episode_ends, episodes=None, obs_horizon: int = 2, pred_horizon: int = 16,
                 action_horizon: int = 8):
        states = np.asarray(states, dtype=np.float32)
        actions = np.asarray(actions, dtype=np.float32)
        ends = np.asarray(episode_ends, dtype=np.int64)
        if states.ndim != 2 or states.shape[1] != OBS_DIM:
            raise ValueError(f"states must have shape (N, {OBS_DIM}), got {states.shape}")
        if actions.shape != (states.shape[0], ACTION_DIM):
            raise ValueError(f"actions must have shape (N={states.shape[0]}, {ACTION_DIM}), got {actions.shape}")
        if len(ends) == 0 or ends[-1] != states.shape[0]:
            raise ValueError(f"episode_ends must end at N={states.shape[0]}, got {ends[-1:] if len(ends) else ends}")
        if not 1 <= obs_horizon <= pred_horizon or not 1 <= action_horizon <= pred_horizon - obs_horizon + 1:
            raise ValueError(f"need 1 <= obs_horizon <= pred_horizon and 1 <= action_horizon <= pred_horizon - "
                             f"obs_horizon + 1; got {obs_horizon}, {pred_horizon}, {action_horizon}")
        starts = np.concatenate([[0], ends[:-1]])
        episodes = np.arange(len(ends)) if episodes is None else np.asarray(episodes, dtype=np.int64)
        if episodes.size == 0 or episodes.min() < 0 or episodes.max() >= len(ends):
            raise ValueError(f"episodes must be non-empty indices in [0, {len(ends) - 1}], got {episodes!r}")
        # a compact buffer of the chosen episodes, then DP's windowing on it
        sel = np.concatenate([np.arange(starts[e], ends[e]) for e in episodes])
        sub_ends = np.cumsum([ends[e] - starts[e] for e in episodes])
        self.episodes = episodes
        self.obs_horizon, self.pred_horizon, self.action_horizon = obs_horizon, pred_horizon, action_horizon
        self.indices = window_indices(sub_ends, pred_horizon, pad_before=obs_horizon - 1, pad_after=action_horizon - 1)
        self.states, self.actions = states[sel], actions[sel]
        self.obs = torch.from_numpy(gather_windows(self.states, self.indices, pred_horizon)[:, :obs_horizon].copy())
        self.action = torch.from_numpy(gather_windows(self.actions, self.indices, pred_horizon))

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i):
        return self.obs[i], self.action[i]

    def normalized(self, obs_norm: MinMaxNormalizer, act_norm: MinMaxNormalizer):
        """(obs (n, obs_horizon, 5), action (n, pred_horizon, 2)) in [-1, 1]."""
        return obs_norm.normalize(self.obs), act_norm.normalize(self.action)


# ----------------------------------------------------------------------------------------------- policy
@dataclass(frozen=True)
class PolicySpec:
    """What a trained policy needs besides its weights (saved with them as JSON).

    noise : 'white' (standard DDPM) or 'colored' (Matérn-nu over the pred_horizon chunk on t_i = i/(t_p-1), with
        `length_scale` and `variance`; the reverse sampler uses the same noise).
    down_dims, diffusion_step_embed_dim, kernel_size : the ConditionalUnet1D.
    num_train_timesteps : the squaredcos_cap_v2 schedule length (100, as DP).
    sampler : 'ddpm' (all training steps) or 'ddim' with `num_inference_steps` and `ddim_eta` (0: deterministic,
        the reverse noise enters only through x_T; 1: DDPM's posterior variance on the strided steps, a stochastic
        sampler that draws the arm's reverse noise at every step, substitution III at a tenth of DDPM's cost).
    clip_sample : x0_hat is clipped to [-clip_sample, clip_sample] in every reverse step (DP: 1.0).
    prediction : 'eta' (default, the paper's literal parameterization: the network outputs the noise eta_hat) or
        'xi' (the network outputs a white xi_hat and eta_hat = L xi_hat, a fixed linear output layer). By the
        whitening identity ||L^{-1}(eta_hat - eta)||^2 = ||xi_hat - xi||^2 (eta = L xi), the Cameron-Martin loss
        of the 'xi' parameterization is the plain MSE on xi: the same minimiser, but the output-space Hessian is
        the identity instead of C^{-1} (condition number 1 instead of lambda_max / lambda_min ~ 1,700 for
        t_p = 16, l = 0.3). With white noise both are the same model.
    """

    obs_horizon: int = 2
    pred_horizon: int = 16
    action_horizon: int = 8
    noise: str = "white"
    length_scale: float = 0.3
    variance: float = 1.0
    nu: float = 1.5
    down_dims: tuple = (32, 64, 128)
    diffusion_step_embed_dim: int = 32
    kernel_size: int = 5
    num_train_timesteps: int = 100
    sampler: str = "ddpm"
    num_inference_steps: int = 100
    ddim_eta: float = 0.0
    clip_sample: float = 1.0
    prediction: str = "eta"
    meta: dict = field(default_factory=dict)  # free plain data (e.g. the training config)

    def __post_init__(self):
        object.__setattr__(self, "down_dims", tuple(int(d) for d in self.down_dims))
        if self.noise not in NOISE_KINDS:
            raise ValueError(f"noise must be one of {NOISE_KINDS}, got {self.noise!r}")
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ValueError(f"num_inference_steps must lie in [1, num_train_timesteps={self.num_train_timesteps}], "
                             f"got {self.num_inference_steps}")
        if not 0.0 <= self.ddim_eta <= 1.0:
            raise ValueError(f"ddim_eta must lie in [0, 1], got {self.ddim_eta!r}")
        if not 1 <= self.obs_horizon <= self.pred_horizon:
            raise ValueError(f"obs_horizon must lie in [1, pred_horizon={self.pred_horizon}], got {self.obs_horizon}")
        if not 1 <= self.action_horizon <= self.pred_horizon - self.obs_horizon + 1:
            raise ValueError(f"action_horizon must lie in [1, pred_horizon - obs_horizon + 1 = "
                             f"{self.pred_horizon - self.obs_horizon + 1}], got {self.action_horizon}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["down_dims"] = list(self.down_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PolicySpec":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown PolicySpec field(s) {sorted(unknown)}")
        return cls(**d)


def make_noise(spec: PolicySpec) -> GaussianNoise:
    """The forward (and reverse) noise of an arm: `WhiteNoise` or `ColoredNoise` over the prediction horizon."""
    if spec.noise == "white":
        return WhiteNoise(spec.pred_horizon)
    return ColoredNoise(spec.pred_horizon, length_scale=spec.length_scale, variance=spec.variance, nu=spec.nu)


def _encode_json(d: dict) -> torch.Tensor:
    return torch.tensor(list(json.dumps(d, sort_keys=True).encode("utf-8")), dtype=torch.uint8)


def _decode_json(t: torch.Tensor) -> dict:
    return json.loads(bytes(t.tolist()).decode("utf-8"))


class DiffusionPolicy(nn.Module):
    """A state-based diffusion policy: normalizers, the noise-prediction U-Net, the noise and the schedule.

    ``policy.predict_action(obs_history)`` maps an observation history (obs_horizon, 5) in env units (or a batch
    (B, obs_horizon, 5)) to the action_horizon x 2 actions to execute, in env units. `sample` returns the whole
    predicted chunk and, on request, the reverse chain of x0_hat (for the inter-step drift diagnostic). The
    object is also a policy callable, ``policy(obs_history) == policy.predict_action(obs_history)``.
    """

    def __init__(self, spec: PolicySpec | None = None, **kwargs):
        super().__init__()
        spec = PolicySpec(**kwargs) if spec is None else (dataclasses.replace(spec, **kwargs) if kwargs else spec)
        self.spec = spec
        self.model = ConditionalUnet1D(ACTION_DIM, global_cond_dim=spec.obs_horizon * OBS_DIM,
                                       diffusion_step_embed_dim=spec.diffusion_step_embed_dim,
                                       down_dims=spec.down_dims, kernel_size=spec.kernel_size)
        self.obs_normalizer = MinMaxNormalizer(OBS_DIM)
        self.action_normalizer = MinMaxNormalizer(ACTION_DIM)
        self.register_buffer("spec_json", _encode_json(spec.to_dict()))
        self.noise = make_noise(spec)
        self.schedule = NoiseSchedule(spec.num_train_timesteps)
        self._generator: torch.Generator | None = None
        self.return_info = False  # forward returns (actions, info) when True (see `forward`)

    # ------------------------------------------------------------------ data plumbing
    def fit_normalizers(self, states, actions) -> "DiffusionPolicy":
        """Fit the min-max ranges on training data (states (N, 5), actions (N, 2), env units)."""
        self.obs_normalizer.fit(states)
        self.action_normalizer.fit(actions)
        return self

    def condition(self, obs_norm: torch.Tensor) -> torch.Tensor:
        """Global condition: the normalized history (B, obs_horizon, 5) flattened to (B, obs_horizon * 5)."""
        return obs_norm.reshape(obs_norm.shape[0], -1)

    def eps(self, x: torch.Tensor, t: torch.Tensor, obs_norm: torch.Tensor) -> torch.Tensor:
        """Predicted noise eta_hat for noisy normalized chunks x (B, pred_horizon, 2) at steps t (B,)."""
        return self.noise_from_output(self.model(x, t, self.condition(obs_norm)))

    def noise_from_output(self, out: torch.Tensor) -> torch.Tensor:
        """eta_hat from the network's output: itself ('eta') or L xi_hat ('xi', see `PolicySpec.prediction`)."""
        return self.noise.color(out) if self.spec.prediction == "xi" else out

    def compute_loss(self, x0: torch.Tensor, obs_norm: torch.Tensor, t: torch.Tensor, eta: torch.Tensor,
                     loss_fn: LossFn, net: nn.Module | None = None) -> torch.Tensor:
        """The denoising loss (`training.denoising_loss`) of normalized action chunks x0 (B, pred_horizon, 2) given
        normalized histories (B, obs_horizon, 5), steps t and noise eta. `net` is the network to call (default
        `model`; a `DistributedDataParallel` wrapper of it when data parallel)."""
        net = self.model if net is None else net
        cond = self.condition(obs_norm)
        return denoising_loss(lambda xt, tt: self.noise_from_output(net(xt, tt, cond)), x0, t, eta, self.schedule,
                              loss_fn)

    def _obs_batch(self, obs_history) -> tuple[torch.Tensor, bool]:
        obs = torch.as_tensor(np.asarray(obs_history, dtype=np.float32))
        single = obs.ndim == 2
        if single:
            obs = obs[None]
        if obs.ndim != 3 or obs.shape[1:] != (self.spec.obs_horizon, OBS_DIM):
            raise ValueError(f"obs_history must have shape ({self.spec.obs_horizon}, {OBS_DIM}) or "
                             f"(B, {self.spec.obs_horizon}, {OBS_DIM}), got {tuple(obs.shape)}")
        if not (torch.isfinite(obs).all() and obs.abs().max() <= OBS_LIMIT):  # else the actions come out NaN
            check_finite_array("obs_history", obs.numpy(), OBS_LIMIT, what="observation")
        return obs, single

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def sample(self, obs_history, generator: torch.Generator | None = None, sampler: str | None = None,
               num_inference_steps: int | None = None, return_chain: bool = False) -> dict[str, Any]:
        """Sample action chunks for observation histories (env units); returns a dict of numpy arrays.

        'chunk' (B, pred_horizon, 2): the whole predicted chunk in env units; 'action' (B, action_horizon, 2): the
        part to execute; 'chunk_normalized': the sampler's output in [-1, 1]. With ``return_chain``: 'x0_hat'
        (n_steps, B, pred_horizon, 2), the normalized clean-chunk estimate after each reverse step, 'x' the states
        of the chain, 't' the steps, and 'drift' (n_steps - 1, B): the inter-step drift ||x0_hat^(k+1) -
        x0_hat^(k)|| (Frobenius norm over the normalized chunk). A single history (obs_horizon, 5) gives B = 1.
        """
        sampler = self.spec.sampler if sampler is None else sampler
        n_inf = self.spec.num_inference_steps if num_inference_steps is None else int(num_inference_steps)
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        obs, _ = self._obs_batch(obs_history)
        obs_n = self.obs_normalizer.normalize(obs)
        B = obs.shape[0]
        shape = (B, self.spec.pred_horizon, ACTION_DIM)
        model = lambda x, t, cond: self.eps(x, t, cond)
        was_training = self.training
        self.eval()
        try:
            if sampler == "ddpm" and n_inf == self.spec.num_train_timesteps:
                out = ddpm_sample(model, shape, self.noise, self.schedule, cond=obs_n, generator=generator,
                                  clip_sample=self.spec.clip_sample, return_chain=return_chain)
            else:  # DDIM (also when a DDPM policy is asked for fewer steps)
                out = ddim_sample(model, shape, self.noise, self.schedule, cond=obs_n, generator=generator,
                                  num_inference_steps=n_inf, eta=self.spec.ddim_eta, clip_sample=self.spec.clip_sample,
                                  return_chain=return_chain)
        finally:
            self.train(was_training)
        x, chain = out if return_chain else (out, None)
        # the last step returns the clipped x0_hat for DDPM; clamp also covers DDIM's final combination
        x = x.clamp(-self.spec.clip_sample, self.spec.clip_sample) if self.spec.clip_sample else x
        chunk = self.action_normalizer.unnormalize(x)
        if not torch.isfinite(chunk).all():
            raise UserError("the sampled actions are not finite", "policy weights", expected="finite weights and "
                            "normalizer ranges (a policy trained to a NaN loss?)")
        lo = self.spec.obs_horizon - 1
        res = {"chunk": chunk.numpy(), "action": chunk[:, lo: lo + self.spec.action_horizon].numpy(),
               "chunk_normalized": x.numpy()}
        if chain is not None:
            x0 = chain["x0_hat"]
            res.update(x0_hat=x0.numpy(), x=chain["x"].numpy(), t=chain["t"].numpy(),
                       drift=(x0[1:] - x0[:-1]).flatten(-2).norm(dim=-1).numpy())
        return res

    def predict_action(self, obs_history, generator: torch.Generator | None = None, **kwargs) -> np.ndarray:
        """The actions to execute, (action_horizon, 2) for one history (obs_horizon, 5), else (B, action_horizon, 2).

        Without a `generator` the policy's own one is used (seeded per episode by `reset`), so an evaluation is
        reproducible whichever worker runs an episode.
        """
        _, single = self._obs_batch(obs_history)
        gen = self._generator_for(obs_history) if generator is None else generator
        a = self.sample(obs_history, generator=gen, **kwargs)["action"]
        return a[0] if single else a

    def reset(self, seed: int | Sequence[int] | None = None) -> None:
        """Start of an episode (called by the evaluator): reseed the sampling generator with `seed`.

        A list of seeds starts a batch of episodes stepped in lockstep (`pusht.evaluate.run_episodes`): each row of
        the observation batch then draws its noise from its own generator, seeded as a lone episode would be.
        """
        if seed is None:
            self._generator = None
        elif isinstance(seed, (list, tuple, np.ndarray)):
            self._generator = [torch.Generator().manual_seed(int(s) % (2**63)) for s in seed]
        else:
            self._generator = torch.Generator().manual_seed(int(seed) % (2**63))

    def select(self, rows: Sequence[int]) -> None:
        """Keep the per-episode generators of `rows` only (episodes of a lockstep batch that are still running)."""
        if isinstance(self._generator, list):
            self._generator = [self._generator[i] for i in rows]

    def _generator_for(self, obs_history):
        gen = self._generator
        if isinstance(gen, list):
            obs, single = self._obs_batch(obs_history)
            if single or obs.shape[0] != len(gen):
                raise ValueError(f"the policy was reset for a batch of {len(gen)} episodes, got observations of "
                                 f"shape {tuple(obs.shape)}")
        return gen

    def forward(self, obs_history, generator: torch.Generator | None = None, **kwargs):
        """``policy(obs_history)``: `predict_action` (a policy callable for the evaluator).

        With ``policy.return_info = True`` it returns ``(actions, info)`` instead, info holding the chunk's mean
        inter-step drift of x0_hat along the reverse chain (kept per call by the evaluator).
        """
        if not self.return_info:
            return self.predict_action(obs_history, generator=generator, **kwargs)
        _, single = self._obs_batch(obs_history)
        gen = self._generator_for(obs_history) if generator is None else generator
        out = self.sample(obs_history, generator=gen, return_chain=True, **kwargs)
        drift = out["drift"].mean(0)
        info = {"drift_mean": float(drift[0]) if single else drift}
        return (out["action"][0] if single else out["action"]), info

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the policy (weights, normalizer ranges, spec as JSON bytes) as one flat tensor state dict."""
        self.spec_json = _encode_json(self.spec.to_dict())
        return save_state_dict(self.state_dict(), path)

    @classmethod
    def read_spec(cls, path: str | os.PathLike) -> PolicySpec:
        """The spec stored in a policy file (read with ``weights_only=True``)."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"policy path={str(path)!r} does not exist")
        sd = read_state_file(path)  # a truncated file or random bytes: one-line CorruptFileError
        if not isinstance(sd, dict) or "spec_json" not in sd:
            raise ValueError(f"{path} is not a DiffusionPolicy file (no 'spec_json' entry)")
        return PolicySpec.from_dict(_decode_json(sd["spec_json"]))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "DiffusionPolicy":
        """Rebuild a saved policy: spec from the file, then weights through the safe `load_state_dict`."""
        return cls(cls.read_spec(path)).load_weights(path).eval()

    def load_weights(self, path: str | os.PathLike) -> "DiffusionPolicy":
        """Load a policy file into this (already built) policy.

        A file written for another spec (architecture, noise, horizons) raises ValueError naming the fields that
        differ; a tensor of the wrong shape raises ValueError naming the tensor (`load_state_dict`).
        """
        other = self.read_spec(path)
        mine, theirs = self.spec.to_dict(), other.to_dict()
        diff = [k for k in mine if k not in ("meta", "sampler", "num_inference_steps", "ddim_eta")
                and mine[k] != theirs[k]]
        if diff:
            raise ValueError(f"policy file {path} was written for another spec: "
                             + ", ".join(f"{k}: file {theirs[k]!r} vs this {mine[k]!r}" for k in diff))
        # the stored bytes may differ in length (meta, fields added since): take the file's own
        self.spec_json = torch.load(path, map_location="cpu", weights_only=True)["spec_json"]
        load_state_dict(self, path)
        self.spec_json = _encode_json(mine)
        return self

    def extra_repr(self) -> str:
        s = self.spec
        return (f"noise={s.noise}, prediction={s.prediction}, down_dims={s.down_dims}, "
                f"horizons=({s.obs_horizon}, {s.pred_horizon}, "
                f"{s.action_horizon}), sampler={s.sampler}({s.num_inference_steps})")


def load_policy(path: str | os.PathLike, sampler: str | None = None, num_inference_steps: int | None = None,
                ddim_eta: float | None = None, return_info: bool = False) -> DiffusionPolicy:
    """`DiffusionPolicy.load` with the inference sampler optionally changed (DDIM defaults to 10 steps).

    `ddim_eta` sets the DDIM stochasticity (0 deterministic, 1 DDPM's variance); `return_info` makes the policy
    return ``(actions, info)`` with the inter-step drift (for diagnostics along rollouts)."""
    policy = DiffusionPolicy.load(path)
    if sampler is not None or num_inference_steps is not None or ddim_eta is not None:
        sampler = policy.spec.sampler if sampler is None else sampler
        if num_inference_steps is None:
            num_inference_steps = policy.spec.num_train_timesteps if sampler == "ddpm" else 10
        policy.spec = dataclasses.replace(policy.spec, sampler=sampler, num_inference_steps=int(num_inference_steps),
                                          ddim_eta=policy.spec.ddim_eta if ddim_eta is None else float(ddim_eta))
    policy.return_info = bool(return_info)
    return policy


def policy_factory(path: str | os.PathLike, sampler: str | None = None, num_inference_steps: int | None = None,
                   ddim_eta: float | None = None, return_info: bool = False):
    """A picklable zero-argument factory of the saved policy at `path` (for `pusht.evaluate.evaluate`)."""
    import functools

    return functools.partial(load_policy, str(path), sampler, num_inference_steps, ddim_eta, return_info)
