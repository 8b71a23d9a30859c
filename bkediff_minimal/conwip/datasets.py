"""WIP forecasting windows: the last ``past`` snapshots of the queues condition a forecast of the next
``horizon`` (the paper: 8 and 16), cut from one long simulated run and split *by time*.

Splits: the run's snapshots are cut into consecutive train | validation | test blocks of the stated fractions,
with ``gap`` snapshots (at least ``past + horizon``, the window length) dropped between blocks, so no window of
one split shares a snapshot with a window of another and the test windows lie in the future of every training
window.

Normalization: per-station z-scores with the mean and standard deviation of the *training* snapshots only,
``z = (q - mean_k) / std_k`` (``WindowSplits.normalize`` / ``denormalize``). Both forecasters see z-scored past
and future; metrics are computed after mapping back to jobs. (The bottleneck holds ~16 jobs and the other
stations ~1, so dividing by the WIP cap would leave five of the six channels near zero.)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .line import LineConfig, simulate_line


@dataclass(frozen=True)
class Windows:
    past: np.ndarray  # (N, past, n_stations), jobs
    future: np.ndarray  # (N, horizon, n_stations), jobs
    start: np.ndarray  # (N,) index of the first past snapshot in the run

    def __len__(self) -> int:
        return len(self.start)


@dataclass(frozen=True)
class WindowSplits:
    train: Windows
    val: Windows
    test: Windows
    mean: np.ndarray  # (n_stations,) training mean
    std: np.ndarray  # (n_stations,) training std
    bounds: dict  # split name -> (first, last + 1) snapshot indices

    def normalize(self, q: np.ndarray) -> np.ndarray:
        return (np.asarray(q, float) - self.mean) / self.std

    def denormalize(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z, float) * self.std + self.mean


def make_windows(queues: np.ndarray, past: int = 8, horizon: int = 16, stride: int = 1,
                 offset: int = 0) -> Windows:
    """All windows (past, future) of a (T, n_stations) queue series, one every `stride` snapshots."""
    q = np.asarray(queues)
    if q.ndim != 2:
        raise ValueError(f"queues must have shape (T, n_stations), got {q.shape}")
    for name, v in (("past", past), ("horizon", horizon), ("stride", stride)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name}={v!r} must be an integer >= 1")
    n = len(q) - past - horizon + 1
    if n < 1:
        raise ValueError(f"a series of {len(q)} snapshots holds no window of past={past} + horizon={horizon}")
    starts = np.arange(0, n, stride)
    idx = starts[:, None] + np.arange(past + horizon)[None]
    w = q[idx].astype(float)
    return Windows(past=w[:, :past], future=w[:, past:], start=starts + offset)


def split_windows(queues: np.ndarray, past: int = 8, horizon: int = 16, fractions=(0.7, 0.15, 0.15),
                  gap: int | None = None, stride: int = 1, eval_stride: int | None = None) -> WindowSplits:
    """Split a queue series by time into train / validation / test windows (see the module docstring)."""
    q = np.asarray(queues)
    gap = past + horizon if gap is None else int(gap)
    if gap < past + horizon:
        raise ValueError(f"gap={gap} must be >= past + horizon = {past + horizon} so splits share no snapshot")
    fr = np.asarray(fractions, float)
    if fr.shape != (3,) or np.any(fr <= 0) or abs(fr.sum() - 1) > 1e-9:
        raise ValueError(f"fractions={fractions!r} must be three positive numbers summing to 1")
    usable = len(q) - 2 * gap
    sizes = np.floor(fr * usable).astype(int)
    b0 = (0, sizes[0])
    b1 = (b0[1] + gap, b0[1] + gap + sizes[1])
    b2 = (b1[1] + gap, min(len(q), b1[1] + gap + sizes[2]))
    bounds = {"train": b0, "val": b1, "test": b2}
    es = stride if eval_stride is None else eval_stride
    parts = {k: make_windows(q[a:b], past, horizon, stride if k == "train" else es, offset=a)
             for k, (a, b) in bounds.items()}
    train_q = q[b0[0]:b0[1]].astype(float)
    mean, std = train_q.mean(0), train_q.std(0)
    std = np.where(std > 0, std, 1.0)  # a station that never moved: leave it unscaled
    return WindowSplits(train=parts["train"], val=parts["val"], test=parts["test"], mean=mean, std=std,
                        bounds=bounds)


def simulate_splits(line: LineConfig, n_steps: int, seed: int, past: int = 8, horizon: int = 16,
                    fractions=(0.7, 0.15, 0.15), stride: int = 1, eval_stride: int | None = None):
    """Simulate one run of `n_steps` snapshots (after the line's warm-up) and split it; returns (splits, trace)."""
    trace = simulate_line(line, n_steps, seed)
    return split_windows(trace.queues, past, horizon, fractions, stride=stride, eval_stride=eval_stride), trace


def starvation_events(paths: np.ndarray, min_run: int = 5) -> np.ndarray:
    """Event per path and station: the queue is empty at `min_run` or more consecutive snapshots.

    `paths` is (..., horizon, n_stations) in jobs; a forecast counts a snapshot as empty when it rounds to 0
    (value < 0.5). Returns a boolean array (..., n_stations). ``min_run=1`` is the literal "the queue hits 0
    within the horizon".
    """
    if int(min_run) != min_run or min_run < 1:
        raise ValueError(f"min_run={min_run!r} must be an integer >= 1")
    empty = np.asarray(paths) < 0.5
    run = np.zeros(empty.shape[:-2] + empty.shape[-1:], dtype=int)
    best = np.zeros_like(run)
    for i in range(empty.shape[-2]):
        run = np.where(empty[..., i, :], run + 1, 0)
        best = np.maximum(best, run)
    return best >= min_run
