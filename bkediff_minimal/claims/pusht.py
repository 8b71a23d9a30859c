"""Rules of the PushT claims P1-P13, P15 and P16 (P14 is spectral: `claims.theory`).

The numbers come from a PushT study (`pusht.study_report.claims` extracts them from a live or recorded study):
per arm a *stat* (`claims.stats.stat`: mean, sd and standard error over seeds, or over episodes for one seed).
Two arms differ only beyond ``K_SE`` = 2 standard errors of the difference.
Over 400 lines for one reason: the rules of one part of the paper are read side by side with their thresholds
(the constants at the top), as `claims.theory` and `claims.manufacturing` hold theirs.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.stats import spearmanr

from .registry import Decision, rule
from .stats import K_SE, above, below, diff, direction, pm, pm_diff

# P1: a "clear" gain of CM over MSE is > 2 s.e. and > 5% of the MSE score
P1_MIN_GAIN = 0.05
# P3-P6: the paper's mean residuals by alpha; a relative change "agrees" within this share of the paper's
P_RESIDUAL_PAPER = {0.0: 0.34, 0.15: 0.28, 0.25: 0.22, 0.5: 0.18, 1.0: 0.11}
P_RESIDUAL_IDS = {0.0: "P2", 0.15: "P3", 0.25: "P4", 0.5: "P5", 1.0: "P6"}
P_REL_TOL = 0.5
# P7: Spearman rho that counts as a (not strict) monotone decrease
P7_RHO = -0.8
# P8: the paper's final training losses (CM vs MSE); relative change agrees within P_REL_TOL of the paper's
P8_PAPER = (0.029, 0.06)
# P11: the window the advantage must grow most in (the paper's steps 300-400)
# P12: the paper's residual thresholds, failure definition and the AUROC levels of the rule
P12_HIGH, P12_LOW, P12_FAIL_REWARD = 0.15, 0.10, 0.5
P12_FAIL_ABOVE, P12_SUCCEED_BELOW = 0.95, 0.9  # share failing above P12_HIGH, succeeding below P12_LOW
P12_AUROC_REPRODUCED, P12_AUROC_PARTLY = 0.8, 0.65
# P13: the share of the CM - MSE gain a mixed arm must reach
P13_SHARE = 0.8
# P15: the paper's setup
P15_PAPER = {"params": 8e6, "t_p": 16, "lr": 1e-4, "seeds": 5}
P15_PARAMS_TOL = 0.25  # "~8M": within 25%
# P16: a "sharp" interval is steeper than this multiple of the median of the others
P16_SHARP = 2.0


def _seeds(seeds) -> str:
    return seeds if isinstance(seeds, str) else ""


def paired_direction(interval: dict) -> str:
    """'higher' / 'lower' if a paired difference's confidence interval lies above / below 0, else 'no difference'."""
    if interval["lo"] > 0:
        return "higher"
    if interval["hi"] < 0:
        return "lower"
    return "no difference"


def _paired_reading(paired: dict | None, what: str, digits: int = 3) -> tuple[str, str | None]:
    """The second reading of P1 / P10 on the evaluation protocol (`pusht.protocol`): `paired` maps a seed convention
    to the paired difference CM - MSE over the same episodes (mean, lo, hi of a bootstrap interval, n). Returns the
    text and the direction shared by every convention ('higher', 'lower', 'no difference'; 'mixed' if they
    disagree; None without a reading)."""
    if not paired:
        return "", None
    dirs = {conv: paired_direction(p) for conv, p in paired.items()}
    parts = [f"{conv}: {p['mean']:+.{digits}f} [{p['lo']:+.{digits}f}, {p['hi']:+.{digits}f}] ({p['n']} episodes)"
             for conv, p in paired.items()]
    first = next(iter(paired.values()))
    level = first.get("level", 0.95)
    if "seeds_a" in first:  # each arm pooled over its seeds (`pusht.protocol.pooled_difference`)
        who = (f"CM seeds {','.join(map(str, first['seeds_a']))} vs MSE seeds "
               f"{','.join(map(str, first['seeds_b']))}, each arm pooled over its seeds")
        how = "two-level (seeds, episodes) bootstrap"
    else:
        who, how = "shipped policies", "bootstrap"
    text = (f"; protocol ({who}, {what} CM - MSE paired over the same episodes, "
            f"{100 * level:.0f}% {how} interval) " + ", ".join(parts))
    shared = set(dirs.values())
    return text, shared.pop() if len(shared) == 1 else "mixed"


def _with_protocol(status: str, study_dir: str, protocol_dir: str | None) -> tuple[str, str]:
    """The study (over seeds) decides; the claim (CM above MSE) holds in a reading whose direction is 'higher'. A
    protocol reading whose verdict differs from the study's makes the claim 'partly'. Returns the status and a
    sentence for the note."""
    if protocol_dir is None:
        return status, ""
    if (protocol_dir == "higher") == (study_dir == "higher"):
        return status, f" The protocol's paired reading ({protocol_dir}) agrees with the study's verdict."
    return "partly", (f" The protocol's paired reading ({protocol_dir}) contradicts the study's ({study_dir}) on the "
                      "same policies: partly.")


@rule("P1")
def p1(*, cm: dict, mse: dict, xi: dict | None = None, protocol: str = "", paired: dict | None = None,
       seeds: str = "") -> Decision:
    """Reproduced if CM beats MSE by more than 2 s.e. and P1_MIN_GAIN; partly if only the xi-parameterized CM
    arm does, or CM's gain is significant but smaller; not reproduced otherwise. `paired` (optional): the
    evaluation protocol's paired score difference CM - MSE per seed convention; a direction that contradicts the
    study's makes it partly (`_with_protocol`)."""
    d, se = diff(cm, mse)
    extra, xi_better = "", False
    if xi is not None and xi["n"]:
        dx, sex = diff(xi, mse)
        xi_better = above(dx, sex)
        extra = f"; colored-CM-xi {pm(xi)} (difference {pm_diff(dx, sex)})"
    if above(d, se) and d / max(mse["mean"], 1e-9) > P1_MIN_GAIN:
        status = "reproduced"
    elif xi_better or above(d, se):
        status = "partly"
    else:
        status = "not reproduced"
    study_dir = direction(d, se)
    where = {"higher": "CM scores significantly above MSE", "lower": "CM scores significantly below MSE",
             "no difference": "CM and MSE do not differ beyond 2 s.e"}[study_dir]
    ptext, pdir = _paired_reading(paired, "score")
    status, agree = _with_protocol(status, study_dir, pdir)
    note = (f"{where}.{agree} Rule: reproduced if CM beats MSE by more than 2 s.e. and {100 * P1_MIN_GAIN:.0f}%; "
            "partly if only the xi-parameterized CM arm (or a smaller gain) does, or if the evaluation protocol's "
            "paired reading contradicts the study's direction. The paper's PushT is image-based with an 8M net and 5 "
            "seeds; here state-based, 1M net (P15).")
    return Decision("P1", f"score colored-CM {pm(cm)} vs white-MSE {pm(mse)} ({protocol}); difference "
                          f"{pm_diff(d, se)}{extra}{ptext}", {"cm": cm, "mse": mse, "xi": xi, "paired": paired},
                    status, note, seeds=seeds)


@rule("P2")
def p2(*, colored_mse: dict, white_mse: dict | None = None, drift_colored_mse: dict | None = None,
       drift_white_mse: dict | None = None, seeds: str = "") -> Decision:
    """The absolute residual has no counterpart (the paper defines neither its normalization nor where it is
    evaluated): ill-defined by construction. The record gives both MSE arms and the drift reading."""
    parts = [f"mean ||R_rev||_H along rollouts, colored noise, MSE loss (alpha = 0): {pm(colored_mse)}"]
    if white_mse is not None and white_mse["n"]:
        parts.append(f"white noise, MSE loss (the paper's MSE arm): {pm(white_mse)}")
    drift = []
    for name, st in (("colored-MSE", drift_colored_mse), ("white-MSE", drift_white_mse)):
        if st is not None and st["n"]:
            drift.append(f"{name} {pm(st)}")
    if drift:
        parts.append("inter-step drift ||x0_hat^(t) - x0_hat^(t+1)|| (the figure caption's reading): "
                     + ", ".join(drift))
    note = ("The paper does not define the residual's normalization, the diffusion times or the points it is "
            "evaluated at, so its absolute value (0.34) has no counterpart; P3-P6 are compared as changes relative "
            "to the colored-MSE arm (alpha = 0 of the mixed family).")
    return Decision("P2", "; ".join(parts),
                    {"colored_mse": colored_mse, "white_mse": white_mse, "drift_colored_mse": drift_colored_mse,
                     "drift_white_mse": drift_white_mse}, "ill-defined in the paper", note, seeds=seeds,
                    by_construction="the paper's residual has no stated normalization, so no measured value can "
                                    "agree or disagree with 0.34.")


def _residual_change(cid: str, alpha: float, residual: dict, base: dict, seeds: str) -> Decision:
    rel = residual["mean"] / base["mean"] - 1
    prel = P_RESIDUAL_PAPER[alpha] / P_RESIDUAL_PAPER[0.0] - 1
    d, se = diff(residual, base)
    if below(d, se) and abs(rel - prel) <= P_REL_TOL * abs(prel):
        status = "reproduced"
    elif below(d, se):
        status = "partly"
    else:
        status = "not reproduced"
    where = {"lower": "lower than at alpha = 0", "higher": "higher than at alpha = 0",
             "no difference": "not different from alpha = 0 beyond 2 s.e."}[direction(d, se)]
    note = (f"The residual is {where} ({pm_diff(d, se)}). Rule: reproduced if the residual is lower than at alpha = 0 "
            f"by more than 2 s.e. and the relative change is within {P_REL_TOL:g} of the paper's; partly if only the "
            "direction holds.")
    return Decision(cid, f"mean ||R_rev||_H, alpha = {alpha:g}: {pm(residual)}; change vs alpha = 0: "
                         f"{100 * rel:+.1f}% (paper {100 * prel:+.1f}%)", {"residual": residual, "rel_change": rel},
                    status, note, seeds=seeds)


@rule("P3")
def p3(*, residual: dict, base: dict, seeds: str = "") -> Decision:
    """Mixed alpha = 0.15 against alpha = 0 (see `_residual_change`)."""
    return _residual_change("P3", 0.15, residual, base, seeds)


@rule("P4")
def p4(*, residual: dict, base: dict, seeds: str = "") -> Decision:
    return _residual_change("P4", 0.25, residual, base, seeds)


@rule("P5")
def p5(*, residual: dict, base: dict, seeds: str = "") -> Decision:
    return _residual_change("P5", 0.5, residual, base, seeds)


@rule("P6")
def p6(*, residual: dict, base: dict, seeds: str = "") -> Decision:
    return _residual_change("P6", 1.0, residual, base, seeds)


def _spearman(x, y) -> float:
    """Spearman's rho (`scipy.stats.spearmanr`: ties share their average rank); NaN for fewer than 2 points."""
    return float(spearmanr(np.asarray(x, float), np.asarray(y, float)).statistic) if len(x) > 1 else float("nan")


@rule("P7")
def p7(*, alphas, residuals: dict, seeds: str = "") -> Decision:
    """`residuals`: alpha -> stat. Reproduced if the mean residual decreases strictly with alpha and each step
    down is not contradicted by a significant rise; partly if Spearman rho <= P7_RHO; not reproduced otherwise."""
    means = np.array([residuals[a]["mean"] for a in alphas])
    steps = [diff(residuals[b], residuals[a]) for a, b in zip(alphas[:-1], alphas[1:])]
    monotone = bool(np.all(np.diff(means) < 0))
    rises = sum(above(d, se) for d, se in steps)
    rho = _spearman(alphas, means)
    status = "reproduced" if monotone else ("partly" if rho <= P7_RHO else "not reproduced")
    resolved = sum(below(d, se) or above(d, se) for d, se in steps)
    note = (f"Rule: reproduced if strictly decreasing in alpha, partly if Spearman rho <= {P7_RHO:g}. "
            f"{resolved} of {len(steps)} neighbouring differences exceed 2 s.e. ({rises} of them rises).")
    return Decision("P7", "mean residual over alpha " + ", ".join(f"{a:g}: {residuals[a]['mean']:.3f}" for a in alphas)
                    + f"; Spearman rho {rho:+.2f}, strictly decreasing: {monotone}",
                    {"alphas": list(alphas), "residual": means.tolist(), "spearman": rho}, status, note, seeds=seeds)


@rule("P16")
def p16(*, alphas, residual_means, seeds: str = "") -> Decision:
    """'Bifurcation' read as the steepest interval of the residual against alpha (slope per unit alpha, the
    alphas being unevenly spaced) containing 0.5 and more than P16_SHARP times the median of the others.
    Reproduced if the residual also falls there (the paper's direction), partly if it rises."""
    alphas = list(alphas)
    means = np.asarray(residual_means, float)
    slopes = np.diff(means) / np.diff(np.array(alphas, float))
    j = int(np.argmax(np.abs(slopes)))
    near_half = alphas[j] <= 0.5 <= alphas[j + 1]
    others = np.delete(np.abs(slopes), j)
    sharp = bool(len(others) and np.abs(slopes[j]) > P16_SHARP * np.median(others))
    falls = bool(slopes[j] < 0)
    status = "reproduced" if (near_half and sharp and falls) else "partly" if (near_half and sharp) else \
        "not reproduced"
    note = ("'Bifurcation' is not defined in the paper; read here as the steepest interval of the residual against "
            "alpha (slope per unit alpha, as the alphas are unevenly spaced) containing 0.5 and more than "
            f"{P16_SHARP:g} times as steep as the median of the others. Reproduced if the residual also falls there "
            "(the paper's direction), partly if it rises.")
    med = float(np.median(others)) if len(others) else float("nan")
    return Decision("P16", f"steepest change of the mean residual between neighbouring alphas: {alphas[j]:g} -> "
                           f"{alphas[j + 1]:g}, slope {slopes[j]:+.3f} per unit alpha (median |slope| of the other "
                           f"intervals {med:.3f}); the residual {'falls' if falls else 'rises'} there",
                    {"alphas": alphas, "residual": means.tolist(), "slopes": slopes.tolist()}, status, note,
                    seeds=seeds)


@rule("P8")
def p8(*, train_cm: dict, train_mse: dict, val_cm: dict, val_mse: dict, train_xi: dict | None = None,
       val_xi: dict | None = None, seeds: str = "") -> Decision:
    """Both losses are per-entry means against unit-variance targets (the CM loss of the whitened error, the MSE
    of the raw one), so the final values compare. Reproduced if CM's is lower by more than 2 s.e. and the relative
    change is within P_REL_TOL of the paper's; partly if only lower; not reproduced otherwise."""
    d, se = diff(train_cm, train_mse)
    rel = train_cm["mean"] / train_mse["mean"] - 1
    prel = P8_PAPER[0] / P8_PAPER[1] - 1
    if below(d, se) and abs(rel - prel) <= P_REL_TOL * abs(prel):
        status = "reproduced"
    elif below(d, se):
        status = "partly"
    else:
        status = "not reproduced"
    where = {"lower": "lower than MSE's", "higher": "higher than MSE's, the opposite of the paper's direction",
             "no difference": "not different from MSE's beyond 2 s.e."}[direction(d, se)]
    vd, vse = diff(val_cm, val_mse)
    extra = ""
    if train_xi is not None and train_xi["n"]:
        extra = f"; colored-CM-xi own loss {pm(train_xi, 4)}, val MSE {pm(val_xi, 4)}"
    note = (f"CM's final loss is {where} ({pm_diff(d, se, 4)}; {100 * rel:+.0f}% vs the paper's "
            f"{100 * prel:+.0f}%). Both losses are per-entry means against unit-variance targets (losses.py), so "
            "they compare; on the same validation noise, the noise-MSE of CM is "
            f"{direction(vd, vse).replace('no difference', 'not different from')}"
            f"{' than' if direction(vd, vse) != 'no difference' else ''} MSE's. Rule: reproduced if CM is lower by "
            f"more than 2 s.e. and the relative change is within {P_REL_TOL:g} of the paper's; partly if only lower.")
    return Decision("P8", f"final training loss (own loss) CM {pm(train_cm, 4)} vs MSE {pm(train_mse, 4)}; "
                          f"validation noise-MSE of the EMA on one draw: CM {pm(val_cm, 4)} vs MSE {pm(val_mse, 4)}"
                          f"{extra}",
                    {"train_cm": train_cm, "train_mse": train_mse, "val_cm": val_cm, "val_mse": val_mse,
                     "rel_change": rel}, status, note, seeds=seeds)


P9_READINGS = {"sd": "standard deviation of the validation loss over the second half of training",
               "abs": "rms epoch-to-epoch change (absolute)", "rel": "rms epoch-to-epoch change (relative)"}


@rule("P9")
def p9(*, mse: dict, cm: dict, seeds: str = "") -> Decision:
    """`mse`, `cm`: reading -> stat over seeds, for the readings of `P9_READINGS`. Decided on 'sd' (the paper's
    words: the variance of the validation loss): reproduced if MSE's exceeds CM's by more than 2 s.e. of the
    difference; not reproduced otherwise. The other readings are shown beside it."""
    d, se = diff(mse["sd"], cm["sd"])
    status = "reproduced" if above(d, se) else "not reproduced"
    others = []
    for k in ("abs", "rel"):
        dk, sek = diff(mse[k], cm[k])
        d_k = 5 if k == "abs" else 4
        others.append(f"{P9_READINGS[k]}: MSE {pm(mse[k], d_k)} vs CM {pm(cm[k], d_k)} (MSE {direction(dk, sek)})")
    where = {"higher": "larger than CM's", "lower": "smaller than CM's, the opposite of the paper's claim",
             "no difference": "not different from CM's beyond 2 s.e."}[direction(d, se)]
    note = (f"MSE's validation-loss spread is {where} ({pm_diff(d, se, 5)}). Decided on the reading closest to the "
            "paper's words (the variance of each arm's own validation loss, second half of training, per seed; spread "
            "over seeds); the epoch-to-epoch readings are beside it. Rule: reproduced if MSE's exceeds CM's by more "
            "than 2 s.e.")
    return Decision("P9", f"{P9_READINGS['sd']}: MSE {pm(mse['sd'], 5)} vs CM {pm(cm['sd'], 5)}; " + "; ".join(others),
                    {"mse": mse, "cm": cm, "difference": d, "se": se}, status, note, seeds=seeds)


@rule("P10")
def p10(*, cm: dict, mse: dict, area_cm: float, area_mse: float, steps: int, paired: dict | None = None,
        seeds: str = "") -> Decision:
    """'Cumulative per-step success' read as the fraction of episodes solved by step t: reproduced if CM's success
    rate exceeds MSE's by more than 2 s.e.; not reproduced otherwise. `paired` (optional): the evaluation
    protocol's paired success difference CM - MSE per seed convention; a contradicting direction makes it partly."""
    d, se = diff(cm, mse)
    study_dir = direction(d, se)
    where = {"higher": "above", "lower": "significantly below", "no difference": "not different from"}[study_dir]
    ptext, pdir = _paired_reading(paired, "success", digits=2)
    status, agree = _with_protocol("reproduced" if above(d, se) else "not reproduced", study_dir, pdir)
    note = (f"CM's success rate is {where} MSE's ({pm_diff(d, se, 2)}).{agree} 'Cumulative per-step success' read as "
            "the fraction of episodes solved by step t; rule: reproduced if CM's success rate exceeds MSE's by more "
            "than 2 s.e.; partly if the evaluation protocol's paired reading contradicts the study's direction.")
    return Decision("P10", f"success rate by step {steps}: CM {pm(cm, 2)} vs MSE {pm(mse, 2)}; mean of the cumulative "
                           f"success curve over steps 1-{steps}: CM {area_cm:.3f} vs MSE {area_mse:.3f}{ptext}",
                    {"cm": cm, "mse": mse, "area_cm": area_cm, "area_mse": area_mse, "paired": paired},
                    status, note, seeds=seeds)


@rule("P11")
def p11(*, edges, gains, ses=None, seeds: str = "") -> Decision:
    """`gains[i]`: growth of the CM - MSE success advantage over steps [edges[i], edges[i+1]), `ses` their standard
    errors. Reproduced if the advantage grows most in the last window and positively beyond 2 s.e."""
    gains = [float(g) for g in gains]
    ses = [float("nan")] * len(gains) if ses is None else [float(s) for s in ses]
    last_max = int(np.argmax(gains)) == len(gains) - 1
    late = last_max and above(gains[-1], ses[-1])
    note = (f"The last window's growth {pm_diff(gains[-1], ses[-1])} "
            + ("is the largest and significant." if late else
               "is the largest but within 2 s.e. of zero." if last_max and gains[-1] > 0 else
               "is not the largest positive one.")
            + f" Rule: reproduced if the advantage grows most, and positively beyond 2 s.e., in the last window "
              f"(steps {edges[-2]}-{edges[-1]}).")
    return Decision("P11", "growth of the CM - MSE success advantage per window of steps: " + ", ".join(
        f"[{a}, {b}): {g:+.3f}" for a, b, g in zip(edges[:-1], edges[1:], gains)) + f" (rollouts of {edges[-1]} steps)",
        {"edges": list(map(int, edges)), "gains": gains, "se": ses}, "reproduced" if late else "not reproduced",
        note, seeds=seeds)


def _p12_reading(r: dict) -> str:
    return (f"AUROC within arms {r['auroc_within']:.3f} ± {r['auroc_within_se']:.3f} ({r['n_arms_within']} arms with "
            f"both outcomes), pooled {r['auroc_pooled']:.2f}; residual > {P12_HIGH:g}: {r['n_above']} rollouts, "
            f"{r['fail_above']:.2f} fail; < {P12_LOW:g}: {r['n_below']} rollouts, {r['succeed_below']:.2f} succeed")


@rule("P12")
def p12(*, paper: dict, no_success: dict | None = None, n: int = 0, steps: int = 300, seeds: str = "") -> Decision:
    """Failure as the paper defines it (max reward < 0.5) decides; `no_success` (no success within the protocol's
    steps) is shown beside it. Each reading: auroc_within (+ _se), auroc_pooled, n_arms_within, n_above,
    fail_above, n_below, succeed_below. Reproduced if the paper's thresholds hold (>= P12_FAIL_ABOVE of the
    rollouts above P12_HIGH fail, > P12_SUCCEED_BELOW below P12_LOW succeed) and the within-arm AUROC >=
    P12_AUROC_REPRODUCED; partly if that AUROC >= P12_AUROC_PARTLY and above 0.5 by more than 2 s.e."""
    r = paper
    lit = bool(r["n_above"] and r["fail_above"] >= P12_FAIL_ABOVE and r["n_below"]
               and r["succeed_below"] > P12_SUCCEED_BELOW)
    a, se = r["auroc_within"], r["auroc_within_se"]
    if lit and a >= P12_AUROC_REPRODUCED:
        status = "reproduced"
    elif np.isfinite(a) and a >= P12_AUROC_PARTLY and above(a - 0.5, se):
        status = "partly"
    else:
        status = "not reproduced"
    measured = f"{n} rollouts, failure = max reward < {P12_FAIL_REWARD:g} (the paper's): {_p12_reading(r)}"
    if no_success is not None:
        measured += f"; failure = no success within {steps} steps: {_p12_reading(no_success)}"
    note = (f"Rule: reproduced if the paper's thresholds hold on our residual scale (>= {P12_FAIL_ABOVE:g} of the "
            f"rollouts above {P12_HIGH:g} fail, > {P12_SUCCEED_BELOW:g} below {P12_LOW:g} succeed) and the within-arm "
            f"AUROC (the pooled one also ranks arms) is >= {P12_AUROC_REPRODUCED:g}; partly if >= "
            f"{P12_AUROC_PARTLY:g} and above chance by more than 2 s.e. Failure as the paper defines it decides; the "
            "thresholds depend on the residual's undefined normalization (P2).")
    return Decision("P12", measured, {"paper_failure": r, "no_success_failure": no_success, "n": n}, status, note,
                    seeds=seeds)


@rule("P13")
def p13(*, mse: dict, cm: dict, mixed: dict, seeds: str = "") -> Decision:
    """`mixed`: alpha -> score stat of the mixed arms (0.5, 0.75). If CM's gain over MSE is not positive beyond
    2 s.e. there is nothing to capture: not reproduced (the note says whether CM is significantly below MSE).
    Otherwise reproduced if every mixed arm reaches P13_SHARE of the gain; not reproduced if one falls short by
    more than 2 s.e.; partly if one falls short within 2 s.e."""
    gain, se = diff(cm, mse)
    frac = {a: (p["mean"] - mse["mean"]) / gain if abs(gain) > 1e-12 else float("nan") for a, p in mixed.items()}
    if not above(gain, se):
        status = "not reproduced"
        why = (f"CM scores significantly below MSE ({pm_diff(gain, se)}): there is no CM improvement to capture, so "
               "the share is not defined." if below(gain, se) else
               f"CM's improvement over MSE ({pm_diff(gain, se)}) is within 2 s.e. of zero, so a share of it is not "
               "measurable.")
    else:
        short = {}
        for a, p in mixed.items():  # p - (mse + share (cm - mse)) and its standard error
            m = p["mean"] - (1 - P13_SHARE) * mse["mean"] - P13_SHARE * cm["mean"]
            s = math.sqrt(p["se"] ** 2 + ((1 - P13_SHARE) * mse["se"]) ** 2 + (P13_SHARE * cm["se"]) ** 2)
            short[a] = (m, s)
        if all(m > 0 for m, _ in short.values()):
            status = "reproduced"
        elif any(below(m, s) for m, s in short.values()):
            status = "not reproduced"
        else:
            status = "partly"
        why = ""
    note = (why + f" Rule: reproduced if every mixed arm reaches > {100 * P13_SHARE:.0f}% of (score CM - score MSE); "
            "not reproduced if one falls short by more than 2 s.e.").strip()
    return Decision("P13", "score " + ", ".join(f"alpha {a:g}: {pm(p)}" for a, p in mixed.items())
                    + f"; fraction of the CM - MSE gain ({gain:+.3f} ± {se:.3f}): "
                    + ", ".join(f"{a:g}: {f:.2f}" for a, f in frac.items()),
                    {"fraction": {str(a): f for a, f in frac.items()}, "gain": gain, "gain_se": se}, status, note,
                    seeds=seeds)


@rule("P15")
def p15(*, params: int, paper_profile_params: int, lr: float, paper_profile_lr: float, t_p: int,
        seeds_finished: dict, image_features: bool = False, encoder: str = "", observation: str = "",
        headline_arms: tuple) -> Decision:
    """The setup, item by item, for the run the headline numbers come from (a recorded study): horizon,
    ~8M-parameter ConditionalUnet1D, image observations, ResNet-18 image features, AdamW lr 1e-4, 5 seeds
    (counted over finished units of the `headline_arms`, the paper's comparison: `pusht.arms.HEADLINE`). `observation` ('state' or 'image'; default from
    `image_features`) and `encoder` (the image encoder, '' for a state policy) say what the policies read. Reproduced
    if every item matches; partly if the horizon matches (the method's grid) but others do not; not reproduced if the
    horizon differs."""
    observation = observation or ("image" if image_features else "state")
    encoder = encoder or ("resnet18" if image_features else "")
    n_seeds = min((seeds_finished.get(a, 0) for a in headline_arms), default=0)
    items = {"t_p = 16": t_p == P15_PAPER["t_p"],
             "~8M parameters": abs(params / P15_PAPER["params"] - 1) <= P15_PARAMS_TOL,
             "image observations": observation == "image",
             "ResNet-18 image features": encoder == "resnet18",
             "AdamW lr 1e-4": math.isclose(lr, P15_PAPER["lr"]),
             "5 seeds": n_seeds >= P15_PAPER["seeds"]}
    status = "reproduced" if all(items.values()) else "partly" if items["t_p = 16"] else "not reproduced"
    seeds_txt = ", ".join(f"{a} {n}" for a, n in seeds_finished.items())
    reads = f"image-based policy ({encoder} encoder)" if observation == "image" else "state-based policy"
    measured = (f"{reads}, ConditionalUnet1D with {params:,} parameters ({paper_profile_params:,} in the paper "
                f"profile), t_p = {t_p}, AdamW lr {lr:g} (paper profile: {paper_profile_lr:g}); finished seeds per "
                f"arm in the recorded study: {seeds_txt or 'none'}")
    note = ("Matches: " + ", ".join(k for k, v in items.items() if v) + "; differs: "
            + (", ".join(k for k, v in items.items() if not v) or "nothing")
            + ". Sizes, encoder and lr are chosen for 2 CPU cores (the paper profile keeps ResNet-18, ~8M, 1e-4 and "
              "5 seeds for a GPU); seeds are counted over finished units, not the plan.")
    return Decision("P15", measured, {"params": params, "paper_profile_params": paper_profile_params, "lr": lr,
                                      "seeds_finished": seeds_finished, "items": items, "observation": observation,
                                      "encoder": encoder}, status, note, seeds="—")
