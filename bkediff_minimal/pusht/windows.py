"""Diffusion Policy's windowing of a demonstration buffer: window indices with edge padding, and the windows.

A training pair is a window of ``pred_horizon`` consecutive steps; windows may start up to ``obs_horizon - 1``
steps before an episode and end ``action_horizon - 1`` steps after it, the missing steps filled by repeating the
first / last step (DP's ``SequenceSampler`` padding).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def window_indices(episode_ends: ArrayLike, sequence_length: int, pad_before: int = 0,
                   pad_after: int = 0) -> np.ndarray:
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


def gather_windows(data: ArrayLike, indices: np.ndarray, sequence_length: int) -> np.ndarray:
    """Windows (n, sequence_length, D) of `data` (N, D) for `indices` from `window_indices`, edge-padded."""
    data = np.asarray(data)
    out = np.empty((len(indices), sequence_length) + data.shape[1:], dtype=data.dtype)
    for k, (b0, b1, s0, s1) in enumerate(indices):
        seg = data[b0:b1]
        out[k, s0:s1] = seg
        out[k, :s0] = seg[0]
        out[k, s1:] = seg[-1]
    return out
