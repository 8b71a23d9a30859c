"""The (observation history, action chunk) training pairs of a set of demonstration episodes, in memory."""
from __future__ import annotations

import numpy as np
import torch

from .normalizer import MinMaxNormalizer
from .spec import ACTION_DIM, OBS_DIM
from .windows import gather_windows, window_indices


class PushTWindowDataset:
    """All (observation history, action chunk) training pairs of a set of episodes, as tensors in memory.

    ``obs`` is (n, obs_horizon, 5) and ``action`` (n, pred_horizon, 2), in env units; `normalized(obs_norm,
    act_norm)` returns the same pairs mapped to [-1, 1]. ``obs_rows`` (n, obs_horizon) are the rows of the
    original buffer that each window observes (for image policies, the frames to gather: `observations`).

    Parameters
    ----------
    states, actions, episode_ends
        the demonstration buffer, shapes (N, 5), (N, 2), (E,) (DP's replay-buffer layout).
    episodes
        which episodes to use (indices into episode_ends; default all), e.g. a train / validation split.
    obs_horizon, pred_horizon, action_horizon
        2, 16, 8 as in Diffusion Policy; windows are padded by obs_horizon - 1 before and action_horizon - 1
        after each episode.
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
        # the buffer rows of each window's observation steps (padding repeats a row): where its frames are
        self.obs_rows = gather_windows(sel, self.indices, pred_horizon)[:, :obs_horizon].copy()
        self.action = torch.from_numpy(gather_windows(self.actions, self.indices, pred_horizon))

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i):
        return self.obs[i], self.action[i]

    def normalized(self, obs_norm: MinMaxNormalizer, act_norm: MinMaxNormalizer) -> tuple[torch.Tensor, torch.Tensor]:
        """(obs (n, obs_horizon, 5), action (n, pred_horizon, 2)) in [-1, 1]."""
        return obs_norm.normalize(self.obs), act_norm.normalize(self.action)
