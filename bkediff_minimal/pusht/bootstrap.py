"""Percentile-bootstrap intervals for scores over episodes, and over (training seeds, episodes).

`bootstrap_ci` resamples episodes; `paired_difference` does so for a - b on the same episodes. An arm trained with
several seeds is a (seeds, episodes) array with every row on the same episodes: `pooled_ci` resamples both levels
(a hierarchical bootstrap), so its interval carries the seed-to-seed spread as well as the episode noise, and
`pooled_difference` does so for arm a minus arm b, the episodes resampled once for both (paired), each arm's seeds
on their own. Every function is deterministic in its `seed`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np


def _check_level(level: float) -> None:
    if not 0.5 < level < 1.0:
        raise ValueError(f"level={level} must lie in (0.5, 1)")


def _percentiles(replicates: np.ndarray, level: float) -> tuple[float, float]:
    lo, hi = np.quantile(replicates, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def bootstrap_ci(values: Sequence[float], level: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Mean of `values` with a percentile-bootstrap interval (resampling episodes with replacement)."""
    v = np.asarray(values, float)
    if v.ndim != 1 or len(v) < 2 or not np.all(np.isfinite(v)):
        raise ValueError(f"values must be >= 2 finite numbers, got shape {v.shape}")
    _check_level(level)
    rng = np.random.default_rng(seed)
    lo, hi = _percentiles(v[rng.integers(0, len(v), size=(int(n_boot), len(v)))].mean(axis=1), level)
    return {"mean": float(v.mean()), "lo": lo, "hi": hi, "n": int(len(v)), "level": level}


def paired_difference(a: Sequence[float], b: Sequence[float], **kw) -> dict:
    """Mean of a - b over the same episodes with its bootstrap interval; 'clear' when the interval excludes 0."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"paired scores need equal shapes, got {a.shape} and {b.shape}")
    ci = bootstrap_ci(a - b, **kw)
    return {**ci, "clear": bool(ci["lo"] > 0 or ci["hi"] < 0)}


def _draw_counts(rng: np.random.Generator, n_boot: int, n: int) -> np.ndarray:
    """(n_boot, n): how often each of n items is drawn in each replicate of n draws with replacement."""
    idx = rng.integers(0, n, size=(n_boot, n))
    return np.bincount((idx + n * np.arange(n_boot)[:, None]).ravel(), minlength=n_boot * n).reshape(
        n_boot, n).astype(float)


def _two_level_means(mats: Sequence[np.ndarray], signs: Sequence[float], n_boot: int, seed: int) -> np.ndarray:
    """Bootstrap replicates of sum_k sign_k * (mean of mats[k] over seeds and episodes): each replicate resamples
    the episodes once (shared by every matrix, which keeps the pairing) and, per matrix, its seeds (rows). The
    resampled mean is a weighted sum with the draw counts as weights, one einsum for all replicates."""
    n_boot, E = int(n_boot), mats[0].shape[1]
    rng = np.random.default_rng(seed)
    ce = _draw_counts(rng, n_boot, E)  # drawn first: with one seed this is `bootstrap_ci`'s draw
    out = np.zeros(n_boot)
    for m, sgn in zip(mats, signs):
        S = m.shape[0]
        out += sgn * np.einsum("bs,se,be->b", _draw_counts(rng, n_boot, S), m, ce) / (S * E)
    return out


def _seed_matrix(scores, what: str) -> np.ndarray:
    m = np.asarray(scores, float)
    if m.ndim == 1:
        m = m[None, :]
    if m.ndim != 2 or m.shape[1] < 2 or not np.all(np.isfinite(m)):
        raise ValueError(f"{what} must be a (seeds, episodes) array of finite numbers with >= 2 episodes, "
                         f"got shape {m.shape}")
    return m


def pooled_ci(scores, level: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Mean of an arm's scores pooled over its training seeds, with a two-level percentile-bootstrap interval.

    `scores` is (seeds, episodes): one row per training seed, every row on the same episodes. Each replicate
    resamples the seeds with replacement and, independently, the episodes. With one seed it is `bootstrap_ci`'s
    interval; with a few seeds the seed level is coarse (three seeds have ten distinct resamples, and a bootstrap
    of S values shrinks their variance by (S - 1) / S), so the interval tends to be narrow and the per-seed means
    are returned beside it (``seed_means``).
    """
    m = _seed_matrix(scores, "scores")
    _check_level(level)
    lo, hi = _percentiles(_two_level_means([m], [1.0], n_boot, seed), level)
    return {"mean": float(m.mean()), "lo": lo, "hi": hi, "n": int(m.shape[1]), "n_seeds": int(m.shape[0]),
            "seed_means": [float(x) for x in m.mean(axis=1)], "level": level}


def pooled_difference(a, b, level: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Arm a minus arm b, each pooled over its seeds ((seeds, episodes) arrays on the same episodes), with the
    two-level bootstrap of `pooled_ci`: the episodes are resampled once for both arms (paired), each arm's seeds
    on their own. 'clear' when the interval excludes 0."""
    a, b = _seed_matrix(a, "a"), _seed_matrix(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"paired scores need the same episodes, got {a.shape[1]} and {b.shape[1]}")
    _check_level(level)
    lo, hi = _percentiles(_two_level_means([a, b], [1.0, -1.0], n_boot, seed), level)
    return {"mean": float(a.mean() - b.mean()), "lo": lo, "hi": hi, "n": int(a.shape[1]),
            "n_seeds_a": int(a.shape[0]), "n_seeds_b": int(b.shape[0]), "level": level,
            "clear": bool(lo > 0 or hi < 0)}
