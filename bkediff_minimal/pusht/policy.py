"""The state-based PushT diffusion policy (Diffusion Policy's low-dimensional recipe, Chi et al. 2023).

Pipeline, as Diffusion Policy's state notebook and ``train_diffusion_unet_lowdim_workspace``:

* data: episodes of states s_k = [agent_x, agent_y, block_x, block_y, block_angle] and commanded actions a_k (agent
  targets in [0, 512]^2). A training pair is a window of ``pred_horizon`` = 16 consecutive steps: the observation
  history is the first ``obs_horizon`` = 2 states of the window and the target is the whole 16-step action chunk.
  Windows may start up to ``obs_horizon - 1`` steps before an episode and end ``action_horizon - 1`` steps after
  it; the missing steps are filled by repeating the first / last step (DP's ``SequenceSampler`` padding,
  `pusht.windows`; the pairs in memory: `pusht.window_dataset.PushTWindowDataset`).
* normalization: every observation and action dimension is mapped min-max to [-1, 1] with ranges fitted on the
  training episodes (`pusht.normalizer.MinMaxNormalizer`, DP's ``LinearNormalizer(mode='limits')``).
* model: a `ConditionalUnet1D` predicts the noise of the 16 x 2 normalized action chunk, conditioned (FiLM) on the
  flattened 2 x 5 normalized observation history (global_cond_dim 10).
* arms of the paper: the forward noise is white (standard DDPM) or Matérn-3/2 colored over the 16-step chunk
  (l = 0.3, sigma^2 = 1, substitution I), the loss MSE, Cameron-Martin or mixed (substitution II; chosen in
  `train`), and the reverse sampler draws the same noise as the forward process (substitution III).
* inference: DDPM over the 100 training steps (default) or DDIM with fewer steps, x0_hat clipped to [-1, 1] as DP's
  ``clip_sample=True``; the chunk is unnormalized and actions ``[obs_horizon - 1, obs_horizon - 1 + action_horizon)``
  are executed (the action aligned with the latest observation and the next 7), as DP does.

A policy is saved as one flat state dict of tensors (network weights, normalizer ranges and the spec,
`pusht.spec.PolicySpec`, as a UTF-8 JSON byte tensor), so `DiffusionPolicy.load` reads it with
``torch.load(weights_only=True)`` through `bkediff_minimal.experiments.load_state_dict`, which raises a clear error
on a shape mismatch.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import nn

from ..diffusion import NoiseSchedule, ddim_sample, ddpm_sample
from ..errors import UserError, check_finite_array
from ..experiments.artifacts import load_state_dict, read_state_file, save_state_dict
from ..nets import ConditionalUnet1D, FrozenInference
from ..nets.vision import ImageConditionedUnet
from ..training import LossFn, denoising_loss
from .normalizer import MinMaxNormalizer
from .observations import FrameHistory, make_encoder
from .spec import ACTION_DIM, OBS_DIM, OBS_LIMIT, SAMPLERS, PolicySpec, make_noise


def _encode_json(d: dict) -> torch.Tensor:
    return torch.tensor(list(json.dumps(d, sort_keys=True).encode("utf-8")), dtype=torch.uint8)


def _decode_json(t: torch.Tensor) -> dict:
    """The spec dict stored as UTF-8 bytes in a uint8 tensor; ValueError for anything else a file may hold."""
    if not (isinstance(t, torch.Tensor) and t.dtype == torch.uint8 and t.dim() == 1):
        raise ValueError(f"the policy file's spec_json is not the spec's bytes (found {type(t).__name__}"
                         + (f" of {t.dtype}, shape {tuple(t.shape)})" if isinstance(t, torch.Tensor) else ")"))
    try:
        d = json.loads(bytes(t.tolist()).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"the policy file's spec_json is not JSON ({str(e)[:80]})") from None
    if not isinstance(d, dict):
        raise ValueError(f"the policy file's spec_json is not a spec (a JSON {type(d).__name__})")
    return d


AGENT_POS_DIM = 2  # what an image policy reads of the state besides its frames: the agent's position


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
        self.image = spec.obs == "image"
        per_step = spec.feature_dim + AGENT_POS_DIM if self.image else OBS_DIM
        unet = ConditionalUnet1D(ACTION_DIM, global_cond_dim=spec.obs_horizon * per_step,
                                 diffusion_step_embed_dim=spec.diffusion_step_embed_dim,
                                 down_dims=spec.down_dims, kernel_size=spec.kernel_size)
        # a state policy's network is the U-Net itself (the recorded policies' files name it `model`)
        self.model = (ImageConditionedUnet(unet, make_encoder(spec.encoder, spec.feature_dim), spec.crop_size)
                      if self.image else unet)
        self.obs_normalizer = MinMaxNormalizer(AGENT_POS_DIM if self.image else OBS_DIM)
        self.action_normalizer = MinMaxNormalizer(ACTION_DIM)
        self.register_buffer("spec_json", _encode_json(spec.to_dict()))
        self.noise = make_noise(spec)
        self.schedule = NoiseSchedule(spec.num_train_timesteps)
        self._generator: torch.Generator | None = None
        # what `sampling_eps` calls: the same outputs, ~1.2x faster (an image policy's U-Net, after `encode`)
        self._frozen_model = FrozenInference(self.model.unet if self.image else self.model)

    # ------------------------------------------------------------------ data plumbing
    @property
    def observation(self) -> str:
        """The observation kind the policy reads ('state' or 'image', `pusht.observations`), for the evaluator."""
        return self.spec.obs

    def fit_normalizers(self, states: ArrayLike, actions: ArrayLike) -> "DiffusionPolicy":
        """Fit the min-max ranges on training data (states (N, 5), actions (N, 2), env units); an image policy
        normalizes the agent's position (the first two state numbers) only."""
        states = np.asarray(states)
        self.obs_normalizer.fit(states[..., :AGENT_POS_DIM] if self.image else states)
        self.action_normalizer.fit(actions)
        return self

    def condition(self, obs_norm) -> tuple:
        """The network's conditioning inputs of normalized observations: for a state policy the history
        (B, obs_horizon, 5) flattened to (B, obs_horizon * 5); for an image policy (a `FrameHistory`) the frames
        as floats in [0, 1] and the agent positions, which the network encodes."""
        if self.image:
            return obs_norm.pixels.float() / 255.0, obs_norm.agent_pos
        return (obs_norm.reshape(obs_norm.shape[0], -1),)

    def eps(self, x: torch.Tensor, t: torch.Tensor, obs_norm) -> torch.Tensor:
        """Predicted noise eta_hat for noisy normalized chunks x (B, pred_horizon, 2) at steps t (B,)."""
        return self.noise_from_output(self.model(x, t, *self.condition(obs_norm)))

    def sampling_eps(self, x: torch.Tensor, t: torch.Tensor, obs_norm: torch.Tensor) -> torch.Tensor:
        """`eps` as the samplers call it, without gradients: the same values, through the frozen copy of the network
        (`nets.frozen`: the same bits, without the Python cost of ~100 modules per call)."""
        if self.image:  # the samplers pass the encoded condition (`sample`)
            return self.noise_from_output(self._frozen_model(x, t, obs_norm))
        return self.noise_from_output(self._frozen_model(x, t, *self.condition(obs_norm)))

    def conditioned_eps(self, obs_norm, batch: int = 512) -> tuple[Callable, torch.Tensor]:
        """``(eps, cond)`` for the samplers and the residuals, which call ``eps(x, t, cond[rows])`` many times per
        observation: a state policy's `eps` with the normalized histories; an image policy's U-Net with the frames
        encoded once (without gradients, `batch` histories at a time), so the encoder does not run per step."""
        if not self.image:
            return self.eps, obs_norm
        with torch.no_grad():
            cond = torch.cat([self.model.encode(*self.condition(obs_norm[i:i + batch]))
                              for i in range(0, len(obs_norm), batch)])
        return (lambda x, t, c: self.noise_from_output(self.model.unet(x, t, c))), cond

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
        return denoising_loss(lambda xt, tt: self.noise_from_output(net(xt, tt, *cond)), x0, t, eta, self.schedule,
                              loss_fn)

    def _obs_batch(self, obs_history) -> tuple[torch.Tensor | FrameHistory, bool]:
        """Observation histories as a batch (a tensor, or a `FrameHistory` of raw positions) and whether one
        history was given; a history of the wrong kind or shape is refused in one line."""
        if self.image:
            return self._frame_batch(obs_history)
        if isinstance(obs_history, dict):
            raise ValueError(f"this policy reads state observations, obs_history of shape ({self.spec.obs_horizon}, "
                             f"{OBS_DIM}); got a dict of {sorted(obs_history)} (frames are for image policies)")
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

    def _frame_batch(self, obs_history) -> tuple[FrameHistory, bool]:
        T, s = self.spec.obs_horizon, self.spec.image_size
        if not isinstance(obs_history, dict) or set(obs_history) != {"pixels", "agent_pos"}:
            got = f"a dict of {sorted(obs_history)}" if isinstance(obs_history, dict) else \
                f"an array of shape {np.shape(obs_history)}"
            raise ValueError(f"this policy reads images: obs_history must be a dict of 'pixels' ({T}, {s}, {s}, 3) "
                             f"uint8 and 'agent_pos' ({T}, 2) (or each with a leading batch axis); got {got}")
        px, pos = np.asarray(obs_history["pixels"]), np.asarray(obs_history["agent_pos"], dtype=np.float32)
        single = px.ndim == 4
        if single:
            px, pos = px[None], pos[None]
        if px.ndim != 5 or px.shape[1:] != (T, s, s, 3):
            raise ValueError(f"obs_history['pixels'] must have shape ({T}, {s}, {s}, 3) or (B, {T}, {s}, {s}, 3), got "
                             f"{px.shape}")
        if px.dtype != np.uint8:
            raise ValueError(f"obs_history['pixels'] must be uint8 frames (0-255, as the camera gives), got {px.dtype}")
        if pos.shape != (px.shape[0], T, AGENT_POS_DIM):
            raise ValueError(f"obs_history['agent_pos'] must have shape ({px.shape[0]}, {T}, 2) beside pixels of "
                             f"shape {px.shape}, got {pos.shape}")
        if not (np.isfinite(pos).all() and np.abs(pos).max() <= OBS_LIMIT):
            check_finite_array("obs_history['agent_pos']", pos, OBS_LIMIT, what="agent position")
        return FrameHistory(torch.from_numpy(px).permute(0, 1, 4, 2, 3), torch.from_numpy(pos)), single

    def normalized_observations(self, obs: torch.Tensor | FrameHistory) -> torch.Tensor | FrameHistory:
        """Observations in the network's units: states (or an image history's agent positions) in [-1, 1]."""
        if self.image:
            return FrameHistory(obs.pixels, self.obs_normalizer.normalize(obs.agent_pos))
        return self.obs_normalizer.normalize(obs)

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def sample(self, obs_history: ArrayLike, generator: torch.Generator | None = None, sampler: str | None = None,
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
        obs_n = self.normalized_observations(obs)
        B = len(obs)
        shape = (B, self.spec.pred_horizon, ACTION_DIM)
        model = self.sampling_eps
        clip = self.spec.clip_sample or None  # 0 means not clipped (the samplers' None), never clamp(-0, 0)
        was_training = self.training
        self.eval()
        try:
            if self.image:  # frames are encoded once per chunk, not once per reverse step
                obs_n = self.conditioned_eps(obs_n)[1]
            if sampler == "ddpm" and n_inf == self.spec.num_train_timesteps:
                out = ddpm_sample(model, shape, self.noise, self.schedule, cond=obs_n, generator=generator,
                                  clip_sample=clip, return_chain=return_chain)
            else:  # DDIM (also when a DDPM policy is asked for fewer steps)
                out = ddim_sample(model, shape, self.noise, self.schedule, cond=obs_n, generator=generator,
                                  num_inference_steps=n_inf, eta=self.spec.ddim_eta, clip_sample=clip,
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

    def predict_action(self, obs_history: ArrayLike, generator: torch.Generator | None = None, **kwargs) -> np.ndarray:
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
            if single or len(obs) != len(gen):
                raise ValueError(f"the policy was reset for a batch of {len(gen)} episodes, got observations of "
                                 f"{len(obs)} histories")
        return gen

    def predict_action_with_info(self, obs_history: ArrayLike, generator: torch.Generator | None = None,
                                 **kwargs) -> tuple[np.ndarray, dict[str, Any]]:
        """`predict_action` and its diagnostics: ``(actions, info)``, info holding the chunk's mean inter-step
        drift of x0_hat along the reverse chain, ``'drift_mean'`` (a float for one history, else (B,))."""
        _, single = self._obs_batch(obs_history)
        gen = self._generator_for(obs_history) if generator is None else generator
        out = self.sample(obs_history, generator=gen, return_chain=True, **kwargs)
        drift = out["drift"].mean(0)
        info = {"drift_mean": float(drift[0]) if single else drift}
        return (out["action"][0] if single else out["action"]), info

    def with_info(self) -> "PolicyWithInfo":
        """This policy as an evaluator callable that returns ``(actions, info)`` (`predict_action_with_info`)."""
        return PolicyWithInfo(self)

    def forward(self, obs_history: ArrayLike, generator: torch.Generator | None = None, **kwargs) -> np.ndarray:
        """``policy(obs_history)``: `predict_action` (a policy callable for the evaluator)."""
        return self.predict_action(obs_history, generator=generator, **kwargs)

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
        mine, theirs = dataclasses.asdict(self.spec), dataclasses.asdict(other)
        diff = [k for k in mine if k not in ("meta", "sampler", "num_inference_steps", "ddim_eta")
                and mine[k] != theirs[k]]
        if diff:
            raise ValueError(f"policy file {path} was written for another spec: "
                             + ", ".join(f"{k}: file {theirs[k]!r} vs this {mine[k]!r}" for k in diff))
        # the stored bytes may differ in length (meta, fields added since): take the file's own
        self.spec_json = torch.load(path, map_location="cpu", weights_only=True)["spec_json"]
        load_state_dict(self, path)
        self.spec_json = _encode_json(self.spec.to_dict())
        return self

    def extra_repr(self) -> str:
        s = self.spec
        return (f"noise={s.noise}, prediction={s.prediction}, down_dims={s.down_dims}, "
                f"horizons=({s.obs_horizon}, {s.pred_horizon}, "
                f"{s.action_horizon}), sampler={s.sampler}({s.num_inference_steps})")


class PolicyWithInfo:
    """A `DiffusionPolicy` as an evaluator callable returning ``(actions, info)`` with the inter-step drift (for
    diagnostics along rollouts): calls go to `DiffusionPolicy.predict_action_with_info`, and ``reset`` /
    ``select`` (lockstep batches) and every other attribute to the policy."""

    def __init__(self, policy: DiffusionPolicy):
        self.policy = policy

    def __call__(self, obs_history: ArrayLike, generator: torch.Generator | None = None,
                 **kwargs) -> tuple[np.ndarray, dict[str, Any]]:
        return self.policy.predict_action_with_info(obs_history, generator=generator, **kwargs)

    def reset(self, seed: int | Sequence[int] | None = None) -> None:
        self.policy.reset(seed)

    def select(self, rows: Sequence[int]) -> None:
        self.policy.select(rows)

    def __getattr__(self, name: str):
        if name == "policy":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.policy, name)


def load_policy(path: str | os.PathLike, sampler: str | None = None, num_inference_steps: int | None = None,
                ddim_eta: float | None = None, return_info: bool = False) -> DiffusionPolicy | PolicyWithInfo:
    """`DiffusionPolicy.load` with the inference sampler optionally changed (DDIM defaults to 10 steps).

    `ddim_eta` sets the DDIM stochasticity (0 deterministic, 1 DDPM's variance); with `return_info` the policy
    comes as `PolicyWithInfo`, returning ``(actions, info)`` with the inter-step drift."""
    policy = DiffusionPolicy.load(path)
    if sampler is not None or num_inference_steps is not None or ddim_eta is not None:
        sampler = policy.spec.sampler if sampler is None else sampler
        if num_inference_steps is None:
            num_inference_steps = policy.spec.num_train_timesteps if sampler == "ddpm" else 10
        policy.spec = dataclasses.replace(policy.spec, sampler=sampler, num_inference_steps=int(num_inference_steps),
                                          ddim_eta=policy.spec.ddim_eta if ddim_eta is None else float(ddim_eta))
    return policy.with_info() if return_info else policy


def policy_factory(path: str | os.PathLike, sampler: str | None = None, num_inference_steps: int | None = None,
                   ddim_eta: float | None = None,
                   return_info: bool = False) -> Callable[[], DiffusionPolicy | PolicyWithInfo]:
    """A picklable zero-argument factory of the saved policy at `path` (for `pusht.evaluate.evaluate`)."""
    return functools.partial(load_policy, str(path), sampler, num_inference_steps, ddim_eta, return_info)
