"""Summaries of the PushT study, its recorded result under ``results/pusht/``, and the claims P1-P13, P15, P16.

`collect` gathers the finished units of a study folder (`pusht.study`), `arm_table` gives per arm the mean and
seed spread of every headline metric, `claims` turns a collected study into claim records (measured value,
status and note from the numbers, by the rules written next to each claim), and `record` writes the recorded
result: ``summary.json`` (arms and units), ``curves.json`` (training histories and success curves),
``episodes.npz`` (per-episode traces), the EMA weights of the best seed of the white-MSE, colored-CM,
colored-CM-xi and colored-MSE arms (``weights/<arm>.pt``), ``provenance.json`` and ``claims/<id>.json``. A unit
folder may hold a ``note.txt`` (what a reader must know about that unit, e.g. an interruption that inflates its
wall time); the record carries it. Only the study command (``python -m bkediff_minimal pusht-study --record``)
calls `record`.

Uncertainty: an arm's spread is the standard deviation over its seeds; with one seed we fall back on the standard
error over its 50 episodes (stated as such). Two arms differ "clearly" when their mean difference exceeds twice the
standard error of the difference.
"""
from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..paths import results_root
from .study import (EXPERIMENT, PushTStudyConfig, load_unit, parse_sampler, parse_unit,
                    study_root, unit_name)

MSE_ARM, CM_ARM, CM_XI_ARM, ZERO_ALPHA_ARM = "white-mse", "colored-cm", "colored-cm-xi", "colored-mse"
ALPHA_ARMS = {0.0: "colored-mse", 0.15: "colored-mixed0.15", 0.25: "colored-mixed0.25", 0.5: "colored-mixed0.5",
              0.75: "colored-mixed0.75", 0.85: "colored-mixed0.85", 1.0: "colored-cm"}


# ------------------------------------------------------------------------------------------- collect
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
    return {"units": units, "planned": list(cfg.plan), "complete": len(units) == len(cfg.plan),
            "sampler": cfg.samplers[0], "samplers": list(cfg.samplers), "score_steps": cfg.score_steps,
            "max_steps": cfg.max_steps}


def _stat(values, episode_sd: float | None = None, n_episodes: int = 0) -> dict:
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


def arm_order(arms) -> list[str]:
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
    """The arm table as Markdown (mean ± sd over seeds; one seed: ± episode standard error, marked *)."""
    def f(st, digits=3):
        if not st["n"]:
            return "—"
        if st["se_over"] == "seeds":
            return f"{st['mean']:.{digits}f} ± {st['sd']:.{digits}f}"
        return f"{st['mean']:.{digits}f} ± {st['se']:.{digits}f}*" if np.isfinite(st["se"]) else f"{st['mean']:.{digits}f}"
    s0 = study["sampler"]
    extra = study["samplers"][1:]
    cols = ["arm", "seeds", f"score ({s0})", "success", f"score {study['max_steps']} steps",
            *[f"score ({s})" for s in extra], "residual R_rev", "drift", "AUROC(R_rev, failure)", "val MSE (EMA)",
            "train min"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in arm_table(study):
        lines.append("| " + " | ".join([r["arm"], ",".join(map(str, r["seeds"])), f(r["score"]), f(r["success_rate"], 2),
                                        f(r["score_long"]), *[f(r[f"{s}/score"]) for s in extra], f(r["rev_mean"]),
                                        f(r["drift_mean"]), f(r["rev_auroc_failure"], 2),
                                        f(r["final_ema_val_mse"], 4),
                                        f"{r['train_wall_s']['mean'] / 60:.0f}"]) + " |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- claims
def _diff(a: dict, b: dict) -> tuple[float, float]:
    """(mean_a - mean_b, standard error of the difference)."""
    return a["mean"] - b["mean"], math.sqrt(a["se"] ** 2 + b["se"] ** 2)


def arm_difference(study: dict, a: str, b: str, key: str = "score") -> tuple[float, float]:
    """(mean of arm `a` - mean of arm `b`, its standard error) for one metric (see `arm_metric`)."""
    return _diff(arm_metric(study, a, key), arm_metric(study, b, key))


def failure_auroc(study: dict, key: str = "rev") -> dict:
    """AUROC of each rollout's mean `key` ('rev', 'rev_cm', 'fwd', 'drift') as a score for failure (no success
    within the protocol): per arm ({arm: (auroc, n rollouts, n failures)}; NaN when an arm has one outcome only),
    'within' (the per-arm AUROCs averaged with weights n over arms with both outcomes) and 'pooled' (all rollouts
    together, which also ranks arms against each other)."""
    from .diagnostics import auroc

    S = study["sampler"]
    per, scores, fails = {}, [], []
    for arm in dict.fromkeys(u["arm"] for u in study["units"]):
        us = arm_units(study, arm)
        sc = np.concatenate([np.asarray(u["diag"][f"{key}_episode"], float) for u in us])
        fl = np.concatenate([~np.asarray(u["eval"][S]["success"], bool) for u in us])
        per[arm] = (auroc(sc, fl), len(fl), int(fl.sum()))
        scores.append(sc)
        fails.append(fl)
    ok = [(a, n) for a, n, _ in per.values() if np.isfinite(a)]
    within = sum(a * n for a, n in ok) / sum(n for _, n in ok) if ok else float("nan")
    sc, fl = (np.concatenate(scores), np.concatenate(fails)) if scores else (np.zeros(0), np.zeros(0, bool))
    return {"per_arm": per, "within": float(within), "n_arms_within": len(ok),
            "pooled": auroc(sc, fl) if len(sc) else float("nan"), "scores": sc, "failed": fl}


def _pm(st: dict, d: int = 3) -> str:
    if st["n"] > 1:
        return f"{st['mean']:.{d}f} ± {st['sd']:.{d}f} (sd over {st['n']} seeds)"
    if not np.isfinite(st["se"]):
        return f"{st['mean']:.{d}f} (1 seed)"
    return f"{st['mean']:.{d}f} (1 seed, episode s.e. {st['se']:.{d}f})"


def _seeds_str(study: dict, arms) -> str:
    return "; ".join(f"{a}: {','.join(str(u['seed']) for u in arm_units(study, a))}" for a in arms
                     if arm_units(study, a))


def _curve(study: dict, arm: str) -> np.ndarray | None:
    us = arm_units(study, arm)
    if not us:
        return None
    return np.mean([np.asarray(u["eval"][study["sampler"]]["success_curve"], float) for u in us], axis=0)


def claims(study: dict) -> list[dict]:
    """Claim records (dicts for `report.record`) for every PushT claim the collected `study` can answer.

    A claim whose arms are missing from the study is skipped (the report then shows it as not yet measured).
    The status of each is decided from the numbers by the rule stated in its note.
    """
    out: list[dict] = []
    has = lambda *arms: all(arm_units(study, a) for a in arms)
    S = study["sampler"]
    proto = f"{study['score_steps']}-step episodes, sampler {S}"

    if has(MSE_ARM, CM_ARM):  # ------------------------------------------------------------ P1
        m, c = arm_metric(study, MSE_ARM, "score"), arm_metric(study, CM_ARM, "score")
        d, se = _diff(c, m)
        extra = ""
        xi_better = False
        if has(CM_XI_ARM):
            x = arm_metric(study, CM_XI_ARM, "score")
            dx, sex = _diff(x, m)
            xi_better = dx > 2 * sex
            extra = f"; colored-CM-xi {_pm(x)} (difference {dx:+.3f} ± {sex:.3f})"
        if d > 2 * se and d / max(m["mean"], 1e-9) > 0.05:
            status = "reproduced"
        elif xi_better or d > 2 * se:
            status = "partly"
        else:
            status = "not reproduced"
        out.append(dict(id="P1", measured=f"score colored-CM {_pm(c)} vs white-MSE {_pm(m)} ({proto}); difference "
                        f"{d:+.3f} ± {se:.3f}{extra}", value={"cm": c, "mse": m}, status=status,
                        seeds=_seeds_str(study, (CM_ARM, MSE_ARM, CM_XI_ARM)),
                        note="Rule: reproduced if CM beats MSE by more than 2 s.e. and 5%; partly if only the "
                             "xi-parameterized CM arm (or a smaller gain) does. The paper's PushT is image-based "
                             "with an 8M net and 5 seeds; here state-based, 1M net (P15)."))

    alphas = [a for a in sorted(ALPHA_ARMS) if has(ALPHA_ARMS[a])]
    res = {a: arm_metric(study, ALPHA_ARMS[a], "rev_mean") for a in alphas}
    paper = {0.0: 0.34, 0.15: 0.28, 0.25: 0.22, 0.5: 0.18, 1.0: 0.11}
    ids = {0.0: "P2", 0.15: "P3", 0.25: "P4", 0.5: "P5", 1.0: "P6"}
    for a, cid in ids.items():  # ------------------------------------------------------------ P2-P6
        if a not in res:
            continue
        r = res[a]
        if a == 0.0:
            out.append(dict(id=cid, measured=f"mean ||R_rev||_H along rollouts, colored noise, MSE loss: {_pm(r)}",
                            value=r, status="ill-defined in the paper", seeds=_seeds_str(study, (ALPHA_ARMS[a],)),
                            note="The paper does not define the residual's normalization, the diffusion times or "
                                 "the points it is evaluated at, so its absolute value (0.34) has no counterpart; "
                                 "P3-P6 are compared as changes relative to this arm."))
            continue
        if 0.0 not in res:
            continue
        rel = r["mean"] / res[0.0]["mean"] - 1
        prel = paper[a] / paper[0.0] - 1
        d, se = _diff(r, res[0.0])
        if d < -2 * se and abs(rel - prel) <= 0.5 * abs(prel):
            status = "reproduced"
        elif d < -2 * se:
            status = "partly"
        else:
            status = "not reproduced"
        out.append(dict(id=cid, measured=f"mean ||R_rev||_H, alpha = {a:g}: {_pm(r)}; change vs alpha = 0: "
                        f"{100 * rel:+.1f}% (paper {100 * prel:+.1f}%)", value={"residual": r, "rel_change": rel},
                        status=status, seeds=_seeds_str(study, (ALPHA_ARMS[a], ALPHA_ARMS[0.0])),
                        note="Rule: reproduced if the residual is lower than at alpha = 0 by more than 2 s.e. and the "
                             "relative change is within half of the paper's; partly if only the direction holds."))

    if len(alphas) >= 4:  # ------------------------------------------------------------------ P7, P16
        means = np.array([res[a]["mean"] for a in alphas])
        diffs = np.diff(means)
        monotone = bool(np.all(diffs < 0))
        rho = _spearman(np.array(alphas), means)
        status = "reproduced" if monotone else ("partly" if rho <= -0.8 else "not reproduced")
        out.append(dict(id="P7", measured="mean residual over alpha " + ", ".join(
            f"{a:g}: {res[a]['mean']:.3f}" for a in alphas) + f"; Spearman rho {rho:+.2f}, strictly decreasing: "
            f"{monotone}", value={"alphas": alphas, "residual": means.tolist(), "spearman": rho}, status=status,
            seeds=_seeds_str(study, [ALPHA_ARMS[a] for a in alphas]),
            note="Rule: reproduced if strictly decreasing in alpha, partly if Spearman rho <= -0.8. Seeds: 1 per "
                 "mixed arm, so neighbouring differences below the episode s.e. are not resolved."))
        # slopes, not raw jumps: the alphas are unevenly spaced (0.5 -> 1 is twice as wide as 0.25 -> 0.5)
        slopes = diffs / np.diff(np.array(alphas, float))
        j = int(np.argmax(np.abs(slopes)))
        near_half = alphas[j] <= 0.5 <= alphas[j + 1]
        others = np.delete(np.abs(slopes), j)
        sharp = bool(len(others) and np.abs(slopes[j]) > 2 * np.median(others))
        falls = bool(slopes[j] < 0)  # the paper's figure: the residual falls with alpha
        st16 = ("reproduced" if (near_half and sharp and falls) else
                "partly" if (near_half and sharp) else "not reproduced")
        out.append(dict(id="P16", measured=f"steepest change of the mean residual between neighbouring alphas: "
                        f"{alphas[j]:g} -> {alphas[j + 1]:g}, slope {slopes[j]:+.3f} per unit alpha (median |slope| "
                        f"of the other intervals {np.median(others) if len(others) else float('nan'):.3f}); the "
                        f"residual {'falls' if falls else 'rises'} there",
                        value={"alphas": alphas, "residual": means.tolist(), "slopes": slopes.tolist()},
                        status=st16, seeds=_seeds_str(study, [ALPHA_ARMS[a] for a in alphas]),
                        note="'Bifurcation' is not defined in the paper; read here as the steepest interval of the "
                             "residual against alpha (slope per unit alpha, as the alphas are unevenly spaced) "
                             "containing 0.5 and more than twice as steep as the median of the others. Reproduced if "
                             "the residual also falls there (the paper's direction), partly if it rises."))

    if has(MSE_ARM, CM_ARM):  # ------------------------------------------------------------ P8, P9
        fm, fc = arm_metric(study, MSE_ARM, "final_train_loss"), arm_metric(study, CM_ARM, "final_train_loss")
        vm, vc = arm_metric(study, MSE_ARM, "final_ema_val_mse"), arm_metric(study, CM_ARM, "final_ema_val_mse")
        extra = ""
        if has(CM_XI_ARM):
            extra = (f"; colored-CM-xi own loss {_pm(arm_metric(study, CM_XI_ARM, 'final_train_loss'), 4)}, val MSE "
                     f"{_pm(arm_metric(study, CM_XI_ARM, 'final_ema_val_mse'), 4)}")
        out.append(dict(id="P8", measured=f"final training loss (own loss) CM {_pm(fc, 4)} vs MSE {_pm(fm, 4)}; "
                        f"fair comparison, validation noise-MSE of the EMA on one draw: CM {_pm(vc, 4)} vs MSE "
                        f"{_pm(vm, 4)}{extra}", value={"train_cm": fc, "train_mse": fm, "val_cm": vc, "val_mse": vm},
                        status="ill-defined in the paper", seeds=_seeds_str(study, (CM_ARM, MSE_ARM)),
                        note="The CM and MSE losses weight the noise modes by 1/lambda_k and 1: their values are on "
                             "different scales, so 'CM loss lower than MSE loss' compares nothing; the chapter "
                             "shows the fair comparison on the same validation noise."))
        cm_v = _val_variability(study, CM_ARM)
        ms_v = _val_variability(study, MSE_ARM)
        out.append(dict(id="P9", measured=f"epoch-to-epoch variability of the validation loss (relative, second half "
                        f"of training): MSE {ms_v:.4f} vs CM {cm_v:.4f}", value={"mse": ms_v, "cm": cm_v},
                        status="reproduced" if ms_v > cm_v else "not reproduced",
                        seeds=_seeds_str(study, (CM_ARM, MSE_ARM)),
                        note="Measured as the rms of relative changes of each arm's own validation loss between "
                             "consecutive epochs over the second half of training (scale-free), mean over seeds."))

        cm_c, ms_c = _curve(study, CM_ARM), _curve(study, MSE_ARM)  # ------------------------ P10, P11
        k = study["score_steps"]
        sc, sm = arm_metric(study, CM_ARM, "success_rate"), arm_metric(study, MSE_ARM, "success_rate")
        d, se = _diff(sc, sm)
        out.append(dict(id="P10", measured=f"success rate by step {k}: CM {_pm(sc, 2)} vs MSE {_pm(sm, 2)}; mean of "
                        f"the cumulative success curve over steps 1-{k}: CM {cm_c[:k].mean():.3f} vs MSE "
                        f"{ms_c[:k].mean():.3f}", value={"cm": sc, "mse": sm, "area_cm": float(cm_c[:k].mean()),
                                                          "area_mse": float(ms_c[:k].mean())},
                        status="reproduced" if d > 2 * se else "not reproduced",
                        seeds=_seeds_str(study, (CM_ARM, MSE_ARM)),
                        note="'Cumulative per-step success' read as the fraction of episodes solved by step t; "
                             "rule: reproduced if CM's success rate exceeds MSE's by more than 2 s.e."))
        T = len(cm_c)
        adv = cm_c - ms_c
        edges = [0, 100, 200, 300, T] if T > 300 else [0, T // 3, 2 * T // 3, T]
        gains = [float(adv[b - 1] - (adv[a - 1] if a else 0.0)) for a, b in zip(edges[:-1], edges[1:])]
        late = int(np.argmax(gains)) == len(gains) - 1 and gains[-1] > 0
        out.append(dict(id="P11", measured="growth of the CM - MSE success advantage per window of steps: " + ", ".join(
            f"[{a}, {b}): {g:+.3f}" for a, b, g in zip(edges[:-1], edges[1:], gains)) + f" (rollouts of {T} steps)",
            value={"edges": edges, "gains": gains}, status="reproduced" if late else "not reproduced",
            seeds=_seeds_str(study, (CM_ARM, MSE_ARM)),
            note="Rule: reproduced if the advantage grows most, and positively, in the last window (steps 300-400)."))

    if study["units"]:  # -------------------------------------------------------------------- P12
        fa = failure_auroc(study, "rev")
        rr, fail, a, a_within = fa["scores"], fa["failed"], fa["pooled"], fa["within"]
        hi, lo = rr > 0.15, rr < 0.10
        q_hi = float(np.mean(fail[hi])) if hi.any() else float("nan")
        q_lo = float(np.mean(~fail[lo])) if lo.any() else float("nan")
        lit = bool(hi.any() and q_hi == 1.0 and lo.any() and q_lo > 0.9)
        status = ("reproduced" if (lit and a_within >= 0.8) else
                  "partly" if (np.isfinite(a_within) and a_within >= 0.65) else "not reproduced")
        out.append(dict(id="P12", measured=f"{len(rr)} rollouts: AUROC of the rollout's mean residual for failure "
                        f"within arms {a_within:.2f} ({fa['n_arms_within']} arms with both outcomes), pooled over arms {a:.2f}; "
                        f"residual > 0.15: {hi.sum()} rollouts, {q_hi:.2f} fail; < 0.10: {lo.sum()} rollouts, "
                        f"{q_lo:.2f} succeed", value={"auroc_within": a_within, "auroc_pooled": a, "n": int(len(rr)),
                                                       "fail_above": q_hi, "succeed_below": q_lo},
                        status=status, seeds=_seeds_str(study, list(dict.fromkeys(u["arm"] for u in study["units"]))),
                        note="'Fail' = no success within the 300-step protocol. Rule: reproduced if the paper's "
                             "thresholds hold on our residual scale and the within-arm AUROC (the pooled one also "
                             "ranks arms) is >= 0.8; partly if >= 0.65. The thresholds depend on the residual's "
                             "undefined normalization (P2)."))

    if has(MSE_ARM, CM_ARM) and any(has(ALPHA_ARMS[a]) for a in (0.5, 0.75)):  # ---------- P13
        m, c = arm_metric(study, MSE_ARM, "score"), arm_metric(study, CM_ARM, "score")
        gain = c["mean"] - m["mean"]
        parts = {a: arm_metric(study, ALPHA_ARMS[a], "score") for a in (0.5, 0.75) if has(ALPHA_ARMS[a])}
        frac = {a: (p["mean"] - m["mean"]) / gain if abs(gain) > 1e-9 else float("nan") for a, p in parts.items()}
        _, se = _diff(c, m)
        if gain <= 2 * se:
            status = "not reproduced"  # the premise (a CM gain over MSE) does not hold here
            why = (f"CM's own improvement over MSE ({gain:+.3f} ± {se:.3f}) is not significant here, so a fraction "
                   "of it is not measurable.")
        else:
            status = "reproduced" if all(f > 0.8 for f in frac.values()) else "not reproduced"
            why = "Rule: reproduced if every mixed arm reaches > 80% of (score CM - score MSE)."
        out.append(dict(id="P13", measured="score " + ", ".join(f"alpha {a:g}: {_pm(p)}" for a, p in parts.items())
                        + f"; fraction of the CM - MSE gain ({gain:+.3f}): " + ", ".join(
                            f"{a:g}: {f:.2f}" for a, f in frac.items()), value={"fraction": frac, "gain": gain},
                        status=status, seeds=_seeds_str(study, [MSE_ARM, CM_ARM] + [ALPHA_ARMS[a] for a in parts]),
                        note=why))
    return out


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1]) if len(x) > 1 else float("nan")


def _val_variability(study: dict, arm: str) -> float:
    vals = []
    for u in arm_units(study, arm):
        v = np.asarray(u["train"]["history"]["val_loss"], float)
        v = v[len(v) // 2:]
        if len(v) > 2:
            vals.append(float(np.sqrt(np.mean((np.diff(v) / v[:-1]) ** 2))))
    return float(np.mean(vals)) if vals else float("nan")


# ---------------------------------------------------------------------------------------------- record
def record(cfg: PushTStudyConfig, root: str | Path | None = None, profile: str = "full",
           weights_arms=(MSE_ARM, CM_ARM, CM_XI_ARM, ZERO_ALPHA_ARM), max_weight_mb: float = 5.0) -> str:
    """Write the finished units of the study as the recorded result ``results/pusht/`` (see module docstring).

    May run before the plan is complete: the summary lists planned and finished units, and the claims are those
    the finished units answer. Returns a one-paragraph description of what was written.
    """
    from ..experiments.canary import experiment as recorded_experiment, record as record_canary
    from ..experiments.recorded import write_provenance
    from ..report import record as record_claim
    from .study import unit_source_hash

    root = Path(root) if root else study_root(profile)
    study = collect(cfg, root)
    if not study["units"]:
        raise ValueError(f"no finished unit under {root}; run the study first")
    out = results_root() / EXPERIMENT
    out.mkdir(parents=True, exist_ok=True)
    S = study["sampler"]
    current = unit_source_hash()
    units = []
    for u in study["units"]:
        t = u["train"]
        units.append(dict(name=u["name"], arm=u["arm"], seed=u["seed"],
                          train={k: t[k] for k in ("wall_s", "samples_per_s", "samples", "flops_per_sample",
                                                   "train_tflop", "matmul_peak_gflops", "fraction_of_peak",
                                                   "torch_threads", "host", "load_avg")},
                          final={k: t["history"][k][-1] for k in ("train_loss", "val_loss", "val_mse", "ema_val_loss",
                                                                   "ema_val_mse")},
                          eval={s: {k: e[k] for k in ("score", "success_rate", "score_long", "success_rate_long",
                                                       "wall_s", "n_episodes")} for s, e in u["eval"].items()},
                          diag={k: v for k, v in u["diag"].items() if not k.endswith("_episode")},
                          source_hash=u["done"]["source_hash"], source_current=u["done"]["source_hash"] == current,
                          finished=u["done"]["finished"],
                          note=(Path(u["dir"]) / "note.txt").read_text().strip()
                          if (Path(u["dir"]) / "note.txt").exists() else ""))
    summary = dict(config=json.loads(cfg.to_json()), profile=profile, planned=study["planned"],
                   finished=[u["name"] for u in study["units"]], complete=study["complete"], sampler=S,
                   arms=arm_table(study), units=units, arm_table_markdown=format_arm_table(study))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    curves = {u["name"]: dict(history=u["train"]["history"],
                              success_curve={s: e["success_curve"] for s, e in u["eval"].items()})
              for u in study["units"]}
    (out / "curves.json").write_text(json.dumps(curves, default=float))
    arrays = {}
    for u in study["units"]:
        w = Path(u["dir"])
        n = u["name"]
        e = u["eval"][S]
        arrays[f"{n}/max_reward"] = np.asarray(e["max_reward"], np.float32)
        arrays[f"{n}/success_step"] = np.asarray(e["success_step"], np.int16)
        for s in study["samplers"][1:]:
            arrays[f"{n}/{s}/max_reward"] = np.asarray(u["eval"][s]["max_reward"], np.float32)
        for k in ("rev", "rev_cm", "fwd", "drift"):
            arrays[f"{n}/{k}_episode"] = np.asarray(u["diag"][f"{k}_episode"], np.float32)
        d = np.load(w / "diag.npz")
        arrays[f"{n}/rev_call"] = d["rev"].astype(np.float32)
        arrays[f"{n}/rev_cm_call"] = d["rev_cm"].astype(np.float32)
        ev = np.load(w / f"eval_{S}.npz")
        arrays[f"{n}/drift_call"] = ev["drift"].astype(np.float32)
        arrays[f"{n}/rewards"] = ev["rewards"].astype(np.float16)
        arrays[f"{n}/jerk_episode"] = action_jerk(ev["actions"], ev["length"]).astype(np.float32)
    best_states = {}
    (out / "weights").mkdir(exist_ok=True)
    weights = {}
    for arm in weights_arms:
        us = arm_units(study, arm)
        if not us:
            continue
        best = max(us, key=lambda u: u["eval"][S]["score"])
        src = Path(best["dir"]) / "policy.pt"
        mb = src.stat().st_size / 2 ** 20
        if mb > max_weight_mb:
            raise ValueError(f"weights of {best['name']} are {mb:.1f} MB > max_weight_mb={max_weight_mb}")
        shutil.copyfile(src, out / "weights" / f"{arm}.pt")
        weights[arm] = dict(file=f"weights/{arm}.pt", unit=best["name"], seed=best["seed"], mb=round(mb, 2),
                            score=best["eval"][S]["score"], success_rate=best["eval"][S]["success_rate"],
                            seeds_start=100000, n_episodes=best["eval"][S]["n_episodes"], sampler=S,
                            max_steps=cfg.max_steps, score_steps=cfg.score_steps)
        ev = np.load(Path(best["dir"]) / f"eval_{S}.npz")
        order = np.argsort(-np.asarray(best["eval"][S]["max_reward"]))
        pick = [int(order[0]), int(order[len(order) // 2]), int(order[-1])]  # best, median, worst rollout
        for i in pick:
            L = int(ev["length"][i])
            arrays[f"rollout/{arm}/{i}/states"] = ev["states"][i, :L + 1].astype(np.float32)
        best_states[arm] = pick
    np.savez_compressed(out / "episodes.npz", **arrays)
    (out / "weights" / "weights.json").write_text(json.dumps(weights, indent=1))
    wall = sum(u["train"]["wall_s"] for u in study["units"])
    eval_wall = sum(e["wall_s"] for u in study["units"] for e in u["eval"].values()) + \
        sum(u["diag"]["wall_s"] for u in study["units"])
    tflop = sum(u["train"]["train_tflop"] for u in study["units"])
    write_provenance(EXPERIMENT, cfg, recorded_experiment(EXPERIMENT).produced_by, wall + eval_wall, training_wall_s=wall,
                     eval_and_diagnostics_wall_s=eval_wall, training_tflop=tflop,
                     units_finished=len(study["units"]), units_planned=len(study["planned"]),
                     complete=study["complete"], rollouts_shown=best_states,
                     units_with_other_source=[u["name"] for u in units if not u["source_current"]],
                     command=f"python -m bkediff_minimal pusht-study --profile {profile} --jobs 2 (then --record)")
    for f in (out / "claims").glob("*.json") if (out / "claims").exists() else []:
        f.unlink()  # claims of an earlier record that the current units may no longer answer
    ids = []
    for c in claims(study):
        note = c["note"] + ("" if study["complete"] else
                            f" Partial study: {len(study['units'])} of {len(study['planned'])} units finished "
                            f"(not run: {', '.join(missing_units(study))}).")
        record_claim(c["id"], c["measured"], status=c["status"], note=note, value=_jsonable(c["value"]),
                     seeds=c["seeds"], produced_by=[record], experiment=EXPERIMENT, profile=profile, recorded=True)
        ids.append(c["id"])
    record_canary(EXPERIMENT)
    return (f"recorded {len(study['units'])}/{len(study['planned'])} units to {out}: training {wall / 3600:.2f} h "
            f"({tflop:.0f} TFLOP), evaluation + diagnostics {eval_wall / 3600:.2f} h; weights "
            f"{sorted(weights)}; claims {ids}")


def missing_units(study: dict) -> list[str]:
    """Planned units ('arm:seed') of `study` that have not finished."""
    have = {f"{u['arm']}:{u['seed']}" for u in study["units"]}
    return [u for u in study["planned"] if u not in have]


def _jsonable(v: Any) -> Any:
    return json.loads(json.dumps(v, default=float))


def load_recorded() -> dict | None:
    """The recorded study (``results/pusht/summary.json`` plus provenance), or None if there is none."""
    from ..experiments.recorded import read_provenance, status

    p = results_root() / EXPERIMENT / "summary.json"
    if not p.exists():
        return None
    s = json.loads(p.read_text())
    s["provenance"] = read_provenance(EXPERIMENT)
    s["standing"] = status(EXPERIMENT)
    s["stale"] = s["standing"]["status"] not in ("current", "verified", "verified (within 1e-5)")
    s["curves"] = json.loads((results_root() / EXPERIMENT / "curves.json").read_text())
    s["episodes"] = dict(np.load(results_root() / EXPERIMENT / "episodes.npz"))
    wj = results_root() / EXPERIMENT / "weights" / "weights.json"
    s["weights"] = json.loads(wj.read_text()) if wj.exists() else {}
    return s


def recorded_study() -> dict | None:
    """The recorded study rebuilt as a `collect`-like dict (units with train/eval/diag), plus 'episodes' (the
    per-episode and per-call arrays of ``episodes.npz``), 'summary', 'provenance', 'weights' and 'stale'; None if
    nothing is recorded. Every figure and claim function takes it like a live study."""
    rec = load_recorded()
    if rec is None:
        return None
    S = rec["sampler"]
    ep = rec["episodes"]
    ss = rec["config"]["score_steps"]
    units = []
    for u in rec["units"]:
        n = u["name"]
        hist = rec["curves"][n]["history"]
        train = dict(u["train"], history=hist, config={"batch_size": int(round(u["train"]["samples"] / hist["step"][-1]))})
        evals = {}
        for s, e in u["eval"].items():
            mr = ep.get(f"{n}/max_reward") if s == S else ep.get(f"{n}/{s}/max_reward")
            d = dict(e, success_curve=rec["curves"][n]["success_curve"][s])
            if mr is not None:
                d["max_reward"] = mr.astype(float).tolist()
            if s == S:
                st = ep[f"{n}/success_step"].astype(int)
                d["success_step"] = st.tolist()
                d["success"] = ((st > 0) & (st <= ss)).tolist()
            evals[s] = d
        diag = dict(u["diag"], **{f"{k}_episode": ep[f"{n}/{k}_episode"].astype(float).tolist()
                                   for k in ("rev", "rev_cm", "fwd", "drift")})
        units.append(dict(name=n, arm=u["arm"], seed=u["seed"], train=train, eval=evals, diag=diag,
                          done={"source_hash": u["source_hash"], "finished": u["finished"]}, note=u.get("note", "")))
    return {"units": units, "planned": rec["planned"], "complete": rec["complete"], "sampler": S,
            "samplers": rec["config"]["samplers"], "score_steps": ss, "max_steps": rec["config"]["max_steps"],
            "episodes": ep, "summary": rec, "provenance": rec["provenance"], "weights": rec["weights"],
            "stale": rec["stale"]}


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


def action_jerk(actions: np.ndarray, lengths) -> np.ndarray:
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


def live_study(cfg: PushTStudyConfig, show_progress: bool = False) -> dict:
    """The study of `cfg`'s plan run live through the artifact cache (`study.run_unit_cached`), as a `collect`-like
    dict: what a chapter trains in its own build (cached after the first)."""
    from .study import run_unit_cached

    units = []
    for unit in cfg.plan:
        arm, seed = parse_unit(unit)
        u = run_unit_cached(cfg, arm, seed, show_progress=show_progress)
        u.update(name=unit_name(arm, seed), arm=arm, seed=seed)
        units.append(u)
    return {"units": units, "planned": list(cfg.plan), "complete": True, "sampler": cfg.samplers[0],
            "samplers": list(cfg.samplers), "score_steps": cfg.score_steps, "max_steps": cfg.max_steps}
