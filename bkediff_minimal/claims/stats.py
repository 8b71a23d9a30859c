"""The statistics the claim rules share: differences with their standard errors, and how to print them.

A *stat* is the dict `pusht.study_report.arm_metric` returns (``mean``, ``sd``, ``se``, ``se_over``, ``n``,
``values``); `stat` builds one from raw per-seed values. The rules call two things a difference only when it
exceeds ``K_SE`` = 2 standard errors (`differs`, `above`, `below`); a difference whose standard error is unknown
(NaN) is never established.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

K_SE = 2.0  # a difference counts only beyond this many standard errors


def stat(values: Iterable[float], se_if_single: float = float("nan"), over: str = "seeds") -> dict:
    """Mean, sd and standard error of per-seed `values` (NaNs dropped); with one value the standard error is
    `se_if_single` (e.g. over episodes), marked by ``se_over = 'episodes'``."""
    v = np.asarray(list(values), float)
    v = v[np.isfinite(v)]
    n = len(v)
    mean = float(v.mean()) if n else float("nan")
    if n > 1:
        sd = float(v.std(ddof=1))
        return {"mean": mean, "sd": sd, "se": sd / math.sqrt(n), "se_over": over, "n": n, "values": v.tolist()}
    return {"mean": mean, "sd": float("nan"), "se": float(se_if_single), "se_over": "episodes", "n": n,
            "values": v.tolist()}


def diff(a: dict, b: dict) -> tuple[float, float]:
    """(mean of `a` - mean of `b`, standard error of the difference) for two independent stats."""
    return a["mean"] - b["mean"], math.sqrt(a["se"] ** 2 + b["se"] ** 2)


def above(d: float, se: float, k: float = K_SE) -> bool:
    """`d` is positive by more than `k` standard errors (False when `se` is unknown)."""
    return bool(np.isfinite(d) and np.isfinite(se) and d > k * se)


def below(d: float, se: float, k: float = K_SE) -> bool:
    return above(-d, se, k)


def differs(d: float, se: float, k: float = K_SE) -> bool:
    """``|d|`` exceeds `k` standard errors: a difference, not noise."""
    return above(d, se, k) or below(d, se, k)


def direction(d: float, se: float, k: float = K_SE) -> str:
    """'higher', 'lower' or 'no difference' (within `k` standard errors)."""
    return "higher" if above(d, se, k) else "lower" if below(d, se, k) else "no difference"


def binomial_se(p: float, n: int) -> float:
    """Standard error of a proportion `p` over `n` trials (NaN for n = 0)."""
    return math.sqrt(max(p * (1 - p), 0.0) / n) if n else float("nan")


def ratio_se(num: np.ndarray, den: np.ndarray) -> tuple[float, float]:
    """(mean(num) / mean(den), its standard error) over paired samples (runs), by the delta method of the ratio
    estimator: var = var(num_i - R den_i) / (n mean(den)^2)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    n = len(num)
    r = float(num.mean() / den.mean())
    if n < 2:
        return r, float("nan")
    return r, float(np.std(num - r * den, ddof=1) / (math.sqrt(n) * abs(den.mean())))


def auroc_se(auc: float, n_pos: int, n_neg: int) -> float:
    """Hanley-McNeil standard error of an AUROC with `n_pos` positives and `n_neg` negatives."""
    if not (np.isfinite(auc) and n_pos and n_neg):
        return float("nan")
    q1, q2 = auc / (2 - auc), 2 * auc ** 2 / (1 + auc)
    var = (auc * (1 - auc) + (n_pos - 1) * (q1 - auc ** 2) + (n_neg - 1) * (q2 - auc ** 2)) / (n_pos * n_neg)
    return float(math.sqrt(max(var, 0.0)))


def paired_total_se(per_run_a: np.ndarray, per_run_b: np.ndarray) -> tuple[float, float]:
    """(sum over runs of a - b, its standard error from the spread of the per-run differences)."""
    d = np.asarray(per_run_a, float) - np.asarray(per_run_b, float)
    n = len(d)
    return float(d.sum()), float(np.std(d, ddof=1) * math.sqrt(n)) if n > 1 else float("nan")


def block_rmse_difference(pred_a: np.ndarray, pred_b: np.ndarray, truth: np.ndarray,
                          n_blocks: int = 20) -> dict:
    """RMSE of two forecasts on the same test windows and the standard error of their difference.

    Neighbouring test windows overlap, so the squared-error difference is averaged per contiguous block of
    windows (`n_blocks`, in window order) and its standard error taken over blocks; the RMSE difference's
    standard error follows by the delta method, se(MSE_a - MSE_b) / (RMSE_a + RMSE_b).
    """
    ea = ((np.asarray(pred_a, float) - truth) ** 2).reshape(len(truth), -1).mean(1)
    eb = ((np.asarray(pred_b, float) - truth) ** 2).reshape(len(truth), -1).mean(1)
    ra, rb = float(np.sqrt(ea.mean())), float(np.sqrt(eb.mean()))
    blocks = [b for b in np.array_split(np.arange(len(truth)), min(n_blocks, len(truth))) if len(b)]
    per = np.array([ea[b].mean() - eb[b].mean() for b in blocks])
    se_mse = float(per.std(ddof=1) / math.sqrt(len(per))) if len(per) > 1 else float("nan")
    return {"rmse_a": ra, "rmse_b": rb, "diff": ra - rb, "se": se_mse / (ra + rb) if ra + rb > 0 else float("nan"),
            "n_blocks": len(blocks)}


# ---------------------------------------------------------------------------------------------- printing
def pm(st: dict, d: int = 3) -> str:
    """'0.908 ± 0.035 (sd over 3 seeds)', '0.791 (1 seed, episode s.e. 0.043)' or '0.791 (1 seed)'."""
    if st["n"] > 1:
        return f"{st['mean']:.{d}f} ± {st['sd']:.{d}f} (sd over {st['n']} seeds)"
    if not np.isfinite(st["se"]):
        return f"{st['mean']:.{d}f} (1 seed)"
    return f"{st['mean']:.{d}f} (1 seed, episode s.e. {st['se']:.{d}f})"


def pm_diff(d: float, se: float, digits: int = 3) -> str:
    return f"{d:+.{digits}f} ± {se:.{digits}f}"
