"""The jerk of a rollout's commanded actions (how jittery the targets are)."""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def action_jerk(actions: np.ndarray, lengths: ArrayLike) -> np.ndarray:
    """Mean squared second difference of the executed actions per episode, ||a_{k+1} - 2 a_k + a_{k-1}||^2 (env
    units^2): how jittery the commanded targets are (the paper attributes MSE's failures to high-frequency
    oscillation). `actions` (N, T, 2), NaN-padded after each episode's `lengths`."""
    actions = np.asarray(actions, float)
    out = np.full(len(actions), np.nan)
    for i, L in enumerate(np.asarray(lengths, int)):
        a = actions[i, :L]
        if len(a) >= 3:
            out[i] = float(np.mean(np.sum((a[2:] - 2 * a[1:-1] + a[:-2]) ** 2, axis=-1)))
    return out
