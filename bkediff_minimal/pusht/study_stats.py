"""Statistics of a PushT study (`pusht.study`): its finished units, per-arm metrics with their spread over seeds,
the arm table, differences between arms, and the failure AUROC of the rollout residuals.

A study is a dict of units (a live one from `collect` or `live_study.live_study`, the recorded one from
`study_record.recorded_study`). Uncertainty: an arm's spread is the standard deviation over its seeds; with one
seed we fall back on the standard error over its 50 episodes (stated as such). Two arms differ "clearly" when their
mean difference exceeds twice the standard error of the difference (`claims.stats`).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable

import numpy as np

from ..claims.stats import auroc_se, diff
from .arms import ALPHA_ARMS, COLORED_CM, COLORED_CM_XI, COLORED_MSE, WHITE_MSE
from .diagnostics import auroc
from .jerk import action_jerk
from .study import PushTStudyConfig, load_unit, parse_unit, unit_name

MSE_ARM, CM_ARM, CM_XI_ARM, ZERO_ALPHA_ARM = WHITE_MSE.name, COLORED_CM.name, COLORED_CM_XI.name, COLORED_MSE.name


def collect(cfg: PushTStudyConfig, root: str | Path) -> dict:
    """The finished units of `cfg.plan` under `root`: {'units': [...], 'planned', 'complete', 'sampler'}."""
    root = Path(root)
    units = []
    for u in cfg.plan:
        arm, seed = parse_unit(u)
        w = root / unit_name(arm, seed)
        if (w / "done").exists():
            d = load_unit(w)
            d.update(arm=arm, seed=seed)
            units.append(d)
    return {"units": units, "planned": list(cfg.plan), "complete": len(units) == len(cfg.plan), "obs": cfg.obs,
            "sampler": cfg.samplers[0], "samplers": list(cfg.samplers), "score_steps": cfg.score_steps,
            "max_steps": cfg.max_steps}


def _stat(values, episode_sd: float | None = None, n_episodes: int = 0) -> dict:
    """A stat of per-seed `values` as `claims.stats.stat` builds one, except that NaN entries stay in 'values'
    (an arm's recorded row lists every seed) and the one-seed standard error is episode_sd / sqrt(n_episodes)."""
    v = np.asarray(values, float)
    n = int(np.isfinite(v).sum())
    mean = float(np.nanmean(v)) if n else float("nan")
    if n > 1:
        sd = float(np.nanstd(v, ddof=1))
        se, kind = sd / math.sqrt(n), "seeds"
    else:
        sd = float("nan")
        se = (episode_sd / math.sqrt(n_episodes)) if (episode_sd is not None and n_episodes) else float("nan")
        kind = "episodes"
    return {"mean": mean, "sd": sd, "se": se, "se_over": kind, "n": n, "values": v.tolist()}


def arm_units(study: dict, arm: str) -> list[dict]:
    """The units (seeds) of `arm` in `study`."""
    return [u for u in study["units"] if u["arm"] == arm]


def arm_metric(study: dict, arm: str, key: str, sampler: str | None = None) -> dict:
    """Mean, seed sd and standard error of one metric of `arm`.

    Keys: eval metrics ('score', 'success_rate', 'score_long', 'success_rate_long'), diag metrics ('rev_mean',
    'rev_cm_mean', 'fwd_mean', 'drift_mean', '<k>_auroc_failure') and training ('final_train_loss',
    'final_val_mse', 'final_ema_val_mse', 'final_ema_val_loss', 'train_wall_s', 'samples_per_s').
    """
    s = sampler or study["sampler"]
    us = arm_units(study, arm)
    if not us:
        return _stat([])
    if key in ("score", "success_rate", "score_long", "success_rate_long"):
        vals = [u["eval"][s][key] for u in us]
        per_ep = {"score": "max_reward", "success_rate": "success"}.get(key)
        ep_sd = float(np.std(np.asarray(us[0]["eval"][s][per_ep], float), ddof=1)) if per_ep and len(us) == 1 else None
        return _stat(vals, ep_sd, us[0]["eval"][s]["n_episodes"])
    if key.startswith("final_"):
        return _stat([u["train"]["history"][key[len("final_"):]][-1] for u in us])
    if key in ("train_wall_s", "samples_per_s", "fraction_of_peak", "train_tflop"):
        return _stat([u["train"][key.replace("train_wall_s", "wall_s")] for u in us])
    vals = [u["diag"][key] for u in us]
    ep = [np.asarray(u["diag"][key.replace("_mean", "_episode")], float) for u in us] if key.endswith("_mean") else []
    ep_sd = float(np.nanstd(ep[0], ddof=1)) if len(us) == 1 and ep else None
    return _stat(vals, ep_sd, len(ep[0]) if ep else 0)


def arm_order(arms: Iterable[str]) -> list[str]:
    """Arms in reading order: white-MSE, then the colored arms by alpha (MSE = 0, mixed, CM = 1), then the others."""
    arms = list(dict.fromkeys(arms))
    alpha = {a: k for k, a in ALPHA_ARMS.items()}
    key = lambda a: (0, 0.0) if a == MSE_ARM else (1, alpha[a]) if a in alpha else (2, 0.0)  # noqa: E731
    return sorted(arms, key=lambda a: (key(a), arms.index(a)))


def arm_table(study: dict) -> list[dict]:
    """One row per arm present: seeds and the mean (sd over seeds) of the headline metrics."""
    keys = ("score", "success_rate", "score_long", "success_rate_long", "rev_mean", "rev_cm_mean", "fwd_mean",
            "drift_mean", "rev_auroc_failure", "final_ema_val_mse", "final_train_loss", "train_wall_s")
    arms = arm_order(u["arm"] for u in study["units"])
    rows = []
    for arm in arms:
        row = {"arm": arm, "seeds": [u["seed"] for u in arm_units(study, arm)]}
        for k in keys:
            row[k] = arm_metric(study, arm, k)
        for s in study["samplers"][1:]:
            row[f"{s}/score"] = arm_metric(study, arm, "score", s)
        rows.append(row)
    return rows


def format_arm_table(study: dict) -> str:
    """The arm table as Markdown (mean ± sd over seeds; one seed: ± episode standard error, marked ``*``)."""
    def f(st, digits=3):
        if not st["n"]:
            return "—"
        if st["se_over"] == "seeds":
            return f"{st['mean']:.{digits}f} ± {st['sd']:.{digits}f}"
        if not np.isfinite(st["se"]):
            return f"{st['mean']:.{digits}f}"
        return f"{st['mean']:.{digits}f} ± {st['se']:.{digits}f}*"
    s0 = study["sampler"]
    extra = study["samplers"][1:]
    cols = ["arm", "seeds", f"score ({s0})", "success", f"score {study['max_steps']} steps",
            *[f"score ({s})" for s in extra], "residual R_rev", "drift", "AUROC(R_rev, failure)", "val MSE (EMA)",
            "train min"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in arm_table(study):
        lines.append("| " + " | ".join([r["arm"], ",".join(map(str, r["seeds"])), f(r["score"]),
                                        f(r["success_rate"], 2),
                                        f(r["score_long"]), *[f(r[f"{s}/score"]) for s in extra], f(r["rev_mean"]),
                                        f(r["drift_mean"]), f(r["rev_auroc_failure"], 2),
                                        f(r["final_ema_val_mse"], 4),
                                        f"{r['train_wall_s']['mean'] / 60:.0f}"]) + " |")
    return "\n".join(lines)


def arm_difference(study: dict, a: str, b: str, key: str = "score") -> tuple[float, float]:
    """(mean of arm `a` - mean of arm `b`, its standard error) for one metric (see `arm_metric`)."""
    return diff(arm_metric(study, a, key), arm_metric(study, b, key))


FAILURES = {"no_success": "no success within the protocol's steps",
            "max_reward": "max reward < 0.5 (the paper's definition)"}


def failed_episodes(study: dict, unit: dict, failure: str = "no_success") -> np.ndarray:
    """Per episode of `unit` (headline sampler): did it fail? `failure`: 'no_success' (no success within the
    protocol's steps) or 'max_reward' (max reward < 0.5, the paper's definition)."""
    e = unit["eval"][study["sampler"]]
    if failure == "no_success":
        return ~np.asarray(e["success"], bool)
    if failure == "max_reward":
        return np.asarray(e["max_reward"], float) < 0.5
    raise ValueError(f"failure={failure!r}; expected one of {sorted(FAILURES)}")


def failure_auroc(study: dict, key: str = "rev", failure: str = "no_success") -> dict:
    """AUROC of each rollout's mean `key` ('rev', 'rev_cm', 'fwd', 'drift') as a score for failure
    (`failed_episodes`; default no success within the protocol): per arm ({arm: (auroc, n rollouts, n failures)};
    NaN when an arm has one outcome only), 'within' (the per-arm AUROCs averaged with weights n over arms with both
    outcomes, with its Hanley-McNeil standard error 'within_se') and 'pooled' (all rollouts together, which also
    ranks arms against each other)."""
    per, scores, fails = {}, [], []
    for arm in dict.fromkeys(u["arm"] for u in study["units"]):
        us = arm_units(study, arm)
        sc = np.concatenate([np.asarray(u["diag"][f"{key}_episode"], float) for u in us])
        fl = np.concatenate([failed_episodes(study, u, failure) for u in us])
        per[arm] = (auroc(sc, fl), len(fl), int(fl.sum()))
        scores.append(sc)
        fails.append(fl)
    ok = [(a, n, k) for a, n, k in per.values() if np.isfinite(a)]
    tot = sum(n for _, n, _ in ok)
    within = sum(a * n for a, n, _ in ok) / tot if ok else float("nan")
    within_se = math.sqrt(sum((n / tot * auroc_se(a, k, n - k)) ** 2 for a, n, k in ok)) if ok else float("nan")
    sc, fl = (np.concatenate(scores), np.concatenate(fails)) if scores else (np.zeros(0), np.zeros(0, bool))
    return {"per_arm": per, "within": float(within), "within_se": float(within_se), "n_arms_within": len(ok),
            "pooled": auroc(sc, fl) if len(sc) else float("nan"), "scores": sc, "failed": fl, "failure": failure}


def unit_arrays(study: dict) -> dict[str, np.ndarray]:
    """Per-unit arrays of a live study read from its unit folders: '<unit>/rev_call', '<unit>/drift_call' (episodes
    x calls), '<unit>/rewards' (episodes x steps, NaN after the end) and '<unit>/jerk_episode'; the recorded study
    carries the same keys in 'episodes'."""
    if "episodes" in study:
        return study["episodes"]
    out = {}
    for u in study["units"]:
        w = Path(u["dir"])
        ev = np.load(w / f"eval_{study['sampler']}.npz")
        d = np.load(w / "diag.npz")
        out[f"{u['name']}/rev_call"] = d["rev"]
        out[f"{u['name']}/rev_cm_call"] = d["rev_cm"]
        out[f"{u['name']}/drift_call"] = ev["drift"]
        out[f"{u['name']}/rewards"] = ev["rewards"]
        out[f"{u['name']}/jerk_episode"] = action_jerk(ev["actions"], ev["length"])
    return out
