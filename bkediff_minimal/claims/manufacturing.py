"""Rules of the manufacturing claims M2-M16 (chapters 20-23; M1 is spectral: `claims.theory`).

The value dicts of M4, M5, M6 and M10 keep the keys `claims.composite.metrics_from_records` reads (the composite
score of M15 takes its forecaster and detector inputs from those records).
"""
from __future__ import annotations

import math

import numpy as np

from .registry import Decision, rule
from .stats import K_SE, above, below, binomial_se, direction, paired_total_se, pm_diff, ratio_se

# M3: the paper's relative RMSE reduction and the least reduction that counts as it
M3_PAPER, M3_MIN_GAIN = 0.284, 0.20
# M4: the paper's normalized RMSEs; the ratio InfDiff / LSTM agrees within this factor
M4_PAPER = (0.124, 0.092)
M4_RATIO_TOL = 1.25
# M5: a base rate above which an event is "almost always" there (recall 1.0 is then trivial)
M5_TRIVIAL_BASE_RATE = 0.8
# M6, M9: P@1 / F1 levels of the rules (the paper: 1.0)
M6_REPRODUCED, M6_PARTLY = 0.95, 0.5
M9_REPRODUCED, M9_PARTLY = 0.95, 0.5
# M7: the paper's SNR (13.05 / 0.96) and the levels of the rule
M7_PAPER = 13.05 / 0.96
M7_REPRODUCED, M7_PARTLY = 10.0, 5.0
# M8: the latency bound, the paper's network size, and how close a measured network must be to count as it
M8_LIMIT_S, M8_PAPER_PARAMS, M8_SIZE_TOL = 1.0, 7.99e6, 0.25
# M10: the paper's value (1/6: a random ranking of six stations)
M10_PAPER = 1 / 6
# M11: the paper's certified fraction and the tolerance
M11_PAPER, M11_TOL = 0.814, 0.01
# M12: a false-positive rate that counts as the paper's 0%, and the number of checks needed to support it
M12_MAX_RATE, M12_MIN_CHECKS = 0.01, 100
# M13: the paper's uncontrolled share outside the envelope and the tolerance (absolute)
M13_PAPER, M13_TOL = 0.4516, 0.05
# M14: the paper's reduction (96%) and the rule's levels
M14_PAPER, M14_REPRODUCED, M14_PARTLY = 0.96, 0.9, 0.3
# M16: the paper's setup
M16_PAPER = {"params": 7.99e6, "steps": 500_000, "epochs": 640}
M16_PARAMS_TOL = 0.05


def _levels(x: float, reproduced: float, partly: float, strict_partly: bool = True) -> str:
    if x >= reproduced:
        return "reproduced"
    if (x > partly) if strict_partly else (x >= partly):
        return "partly"
    return "not reproduced"


@rule("M2")
def m2(*, eps: float, train_steps: int, params: int) -> Decision:
    """The paper's 2 sqrt(eps) is not a proven bound (unstated C1 = 2, Theorem 1's e^{-T/2} dropped) and eps
    depends on unstated normalizations: ill-defined by construction. The note says whether it is vacuous."""
    bound = 2 * math.sqrt(eps)
    vacuous = bound >= 1
    return Decision(
        "M2", f"best validation CM loss eps = {eps:.4f}; 2 sqrt(eps) = {bound:.3f}"
              f"{' (>= 1: vacuous as a TV bound)' if vacuous else ''} ({train_steps} steps, {params:,} parameters)",
        {"eps": eps, "bound": bound}, "ill-defined in the paper",
        "The number depends on the data normalization and the loss's averaging, which the paper does not state, and "
        "the total denoising loss has a floor above 0 even for the exact denoiser.",
        by_construction="2 sqrt(eps) uses an unstated constant C1 = 2 and drops Theorem 1's e^{-T/2} term, so it is "
                        "not a proven TV bound whatever eps is.")


@rule("M3")
def m3(*, rmse_infdiff: float, rmse_lstm: float, se_diff: float, rmse_colored_mse: float,
       rmse_persistence: float, rmse_train_mean: float, rmse_literal: float, variant: str) -> Decision:
    """Reproduced if InfDiff's RMSE is lower than the LSTM's by more than 2 s.e. and by at least M3_MIN_GAIN;
    partly if lower beyond 2 s.e. but by less; not reproduced otherwise (the note says which way it goes).

    `rmse_infdiff` is InfDiff's variant chosen on validation RMSE (`variant`: 'cm', the paper's parameterization
    predicting the colored noise eta, or 'cm-xi', predicting the white draw xi); `rmse_literal` is the paper's
    literal method ('cm'), shown beside it whichever was chosen."""
    d = rmse_infdiff - rmse_lstm
    gain = 1 - rmse_infdiff / rmse_lstm
    lower = below(d, se_diff)
    status = "reproduced" if lower and gain >= M3_MIN_GAIN else "partly" if lower else "not reproduced"
    how = {"lower": f"InfDiff is lower by {100 * gain:.1f}% (paper {100 * M3_PAPER:.1f}%)",
           "higher": "the LSTM, trained with MSE, estimates the conditional mean directly and has the lower RMSE; "
                     "this agrees with M4's table, not with M3",
           "no difference": "InfDiff and the LSTM do not differ beyond 2 s.e"}[direction(d, se_diff)]
    chosen = ("the paper's CM (eta) forecaster" if variant == "cm" else
              f"CM predicting xi, chosen on validation over the paper's literal CM (eta) forecaster, whose RMSE is "
              f"{rmse_literal:.3f} ({rmse_literal / rmse_lstm - 1:+.1%} against the LSTM)")
    note = (f"Same test windows, book-size networks; InfDiff here is {chosen}; colored + MSE arm: "
            f"{rmse_colored_mse:.3f}. Difference {pm_diff(d, se_diff)} jobs (s.e. over blocks of test windows): "
            f"{how}. Rule: reproduced if InfDiff is lower by more than 2 s.e. and by at least "
            f"{100 * M3_MIN_GAIN:.0f}%, partly if lower by less.")
    literal = "" if variant == "cm" else f", literal CM (eta) {rmse_literal:.3f}"
    return Decision("M3", f"InfDiff ({variant}) RMSE {rmse_infdiff:.3f} vs LSTM {rmse_lstm:.3f} jobs ({-gain:+.1%})"
                          f"{literal}; persistence {rmse_persistence:.3f}, training mean {rmse_train_mean:.3f}",
                    {"infdiff": rmse_infdiff, "lstm": rmse_lstm, "relative": -gain, "se_diff": se_diff,
                     "literal": rmse_literal, "variant": variant}, status, note)


@rule("M4")
def m4(*, nrmse_infdiff: float, nrmse_lstm: float, se_diff: float, over_std_infdiff: float,
       over_std_lstm: float) -> Decision:
    """M4's table has InfDiff's normalized RMSE above the LSTM's (ratio 0.124 / 0.092). The normalization divides
    both by the same number, so the ordering is M3's reversed by construction; what M4 adds is the size of the
    gap. Reproduced if InfDiff is higher by more than 2 s.e. and the ratio is within M4_RATIO_TOL of the paper's;
    partly if only higher; not reproduced otherwise."""
    d = nrmse_infdiff - nrmse_lstm
    ratio = nrmse_infdiff / nrmse_lstm
    pratio = M4_PAPER[0] / M4_PAPER[1]
    higher = above(d, se_diff)
    close = pratio / M4_RATIO_TOL <= ratio <= pratio * M4_RATIO_TOL
    status = "reproduced" if higher and close else "partly" if higher else "not reproduced"
    note = (f"InfDiff / LSTM = {ratio:.2f} (paper {pratio:.2f}); difference {pm_diff(d, se_diff, 4)}: InfDiff "
            f"{direction(d, se_diff).replace('no difference', 'not different beyond 2 s.e.')}. The paper's "
            f"normalization is unstated, so only the ratio compares. Rule: reproduced if InfDiff is higher by more "
            f"than 2 s.e. and the ratio is within a factor {M4_RATIO_TOL:g} of the paper's, partly if only higher. "
            "The ordering itself holds by construction opposite to M3's (RMSE / cap divides both by the same cap), "
            "so M3 and M4 cannot both hold; what M4 adds is the size of the gap.")
    return Decision("M4", f"normalized RMSE (RMSE / WIP cap) InfDiff {nrmse_infdiff:.4f} vs LSTM {nrmse_lstm:.4f}; "
                          f"RMSE / target std {over_std_infdiff:.3f} vs {over_std_lstm:.3f}",
                    {"infdiff": nrmse_infdiff, "lstm": nrmse_lstm, "ratio": ratio, "se_diff": se_diff}, status, note)


@rule("M5")
def m5(*, run: int, recall_infdiff: float, precision_infdiff: float, recall_lstm: float,
       literal_base_rate: float, literal_recall_infdiff: float, literal_recall_always: float) -> Decision:
    """The paper does not define the event: ill-defined by construction. The note says whether the literal event
    ("a queue hits 0 within the horizon") is so frequent that recall 1.0 is trivial."""
    trivial = literal_base_rate >= M5_TRIVIAL_BASE_RATE and literal_recall_always == 1.0
    note = ("Read literally (a queue hits 0 within the horizon) the event "
            + (f"happens in {100 * literal_base_rate:.0f}% of (window, station) pairs of this line, so recall 1.0 is "
               "trivial (an always-yes detector has it)" if trivial else
               f"has base rate {100 * literal_base_rate:.0f}%, so recall alone says little")
            + "; with a sustained-idling event recall depends on the decision threshold and is reported with its "
              "precision.")
    return Decision("M5", f"starvation (empty >= {run} consecutive steps) recall: InfDiff paths {recall_infdiff:.3f} "
                          f"(precision {precision_infdiff:.3f}), LSTM {recall_lstm:.3f}; literal 'hits 0' event: base "
                          f"rate {literal_base_rate:.3f}, InfDiff recall {literal_recall_infdiff:.3f}, always-yes "
                          f"recall {literal_recall_always:.3f}",
                    {"recall_infdiff": recall_infdiff, "precision_infdiff": precision_infdiff,
                     "recall_lstm": recall_lstm, "literal_base_rate": literal_base_rate}, "ill-defined in the paper",
                    note, by_construction="the paper defines no starvation event, so its recall has no measurable "
                                          "counterpart; the numbers show two readings.")


@rule("M6")
def m6(*, p_at_1: dict, n_runs: int, follow_run, follow_train) -> Decision:
    """`p_at_1`: detector -> Precision@1 ('residual', 'mean_queue', 'random', ...). Reproduced if the residual
    detector's P@1 >= M6_REPRODUCED, partly if > M6_PARTLY. The note says whether the mean queue does as well and
    where the residual follows a moved bottleneck."""
    p = p_at_1["residual"]
    status = _levels(p, M6_REPRODUCED, M6_PARTLY)
    mq = p_at_1.get("mean_queue", float("nan"))
    se = binomial_se(p, n_runs)
    st = lambda bs: [f"S{b + 1}" for b in bs]  # noqa: E731
    note = ("The residual is our definition (reverse-time residual of the trained denoiser, per-station H-norm); the "
            "paper's u-hat is undefined. "
            + (f"On this line the mean queue alone identifies the bottleneck as often (P@1 {mq:.2f}); "
               if np.isfinite(mq) and mq >= p else "")
            + f"moved to other positions, the residual follows the bottleneck (P@1 >= 0.8) only at {st(follow_run)} "
              f"with per-run normalization and at {st(follow_train)} with the training statistics. Rule: reproduced "
              f"if P@1 >= {M6_REPRODUCED:g} (binomial s.e. {se:.2f}), partly if > {M6_PARTLY:g}.")
    return Decision("M6", f"residual detector Precision@1 = {p:.2f} over {n_runs} runs (truth: LP shadow prices); "
                          f"mean-queue detector {mq:.2f}, random {p_at_1.get('random', float('nan')):.2f}",
                    dict(p_at_1), status, note)


@rule("M7")
def m7(*, residual_scores: np.ndarray, queue_scores: np.ndarray, bottleneck: int) -> Decision:
    """`*_scores`: (runs, stations) per-run scores; SNR = mean at the bottleneck / mean at the others, with its
    delta-method standard error over runs. Reproduced if SNR >= M7_REPRODUCED, partly if >= M7_PARTLY, both only if
    the SNR exceeds 1 by more than 2 s.e.; not reproduced otherwise."""
    def snr(scores):
        sc = np.asarray(scores, float)
        b = sc[:, bottleneck]
        o = np.delete(sc, bottleneck, axis=1).mean(1)
        r, se = ratio_se(b, o)
        return r, se, float(b.mean()), float(o.mean())

    r, se, mb, mo = snr(residual_scores)
    qr, _, qb, qo = snr(queue_scores)
    above_one = above(r - 1, se)
    status = _levels(r, M7_REPRODUCED, M7_PARTLY, strict_partly=False) if above_one else "not reproduced"
    factor = M7_PAPER / r if r > 0 else float("inf")
    note = ("Absolute residual values depend on the undefined u-hat, the data normalization and the network; only the "
            f"ratio compares: {r:.2f} ± {se:.2f} against the paper's {M7_PAPER:.1f}"
            + (f", {factor:.0f}x below it" if factor >= 2 else f", {factor:.1f}x below it" if factor > 1 else "")
            + ("" if above_one else ", not above 1 by 2 s.e. (the bottleneck does not stand out)")
            + (f"; the plain mean queue gives more ({qr:.1f})." if qr > r else ".")
            + f" Rule: reproduced if SNR >= {M7_REPRODUCED:g}, partly if >= {M7_PARTLY:g}, each only if above 1 by 2 s.e.")
    return Decision("M7", f"mean residual at S{bottleneck + 1} {mb:.4g} vs {mo:.4g} at the others (SNR {r:.2f} ± "
                          f"{se:.2f}); mean queue: {qb:.3g} vs {qo:.3g} (SNR {qr:.1f})",
                    {"residual_bottleneck": mb, "residual_others": mo, "snr": r, "snr_se": se, "queue_snr": qr},
                    status, note)


@rule("M8")
def m8(*, latency_s: float, latency_exact_s: float, params: int, probes: int, n_s: int, device: str = "cpu",
       paper_size_latency_s: float | None = None, paper_size_params: int | None = None) -> Decision:
    """The claim is about the paper's ~8M network on one GPU. Reproduced if a network within M8_SIZE_TOL of that
    size computes every station's residual of one window in < M8_LIMIT_S (on a GPU, or on a CPU, which then
    meets the bound a fortiori); not reproduced if it does not on a GPU; partly otherwise (only a smaller network
    meets the bound, or the paper's size is measured on a CPU only)."""
    size_ok = paper_size_params is not None and abs(paper_size_params / M8_PAPER_PARAMS - 1) <= M8_SIZE_TOL
    fast_paper = size_ok and paper_size_latency_s is not None and paper_size_latency_s < M8_LIMIT_S
    if fast_paper:
        status = "reproduced"
    elif size_ok and device == "gpu":
        status = "not reproduced"
    else:
        status = "partly"
    parts = [f"{latency_s * 1e3:.0f} ms for all six stations' residuals of one window with this profile's "
             f"{params:,}-parameter network on one {device.upper()} thread ({probes} Hutchinson probes, {n_s} s "
             f"values); exact trace {latency_exact_s * 1e3:.0f} ms"]
    if paper_size_latency_s is not None:
        parts.append(f"paper-size network ({paper_size_params:,} parameters, untrained: the cost does not depend on "
                     f"the weights) {paper_size_latency_s * 1e3:.0f} ms")
    note = ("Measured without a GPU. " + (
        "The paper-size network meets the 1 s bound on one CPU thread." if fast_paper else
        "At the paper's size one CPU thread needs more than 1 s; the paper's configuration (one GPU) is not "
        "measured here." if size_ok else "The paper's ~8M network is not measured.")
        + f" Rule: reproduced only if a network within {100 * M8_SIZE_TOL:.0f}% of 7.99M parameters meets "
          f"{M8_LIMIT_S:g} s.")
    return Decision("M8", "; ".join(parts),
                    {"latency_s": latency_s, "latency_exact_s": latency_exact_s, "params": params,
                     "paper_size_latency_s": paper_size_latency_s, "paper_size_params": paper_size_params,
                     "device": device}, status, note)


@rule("M9")
def m9(*, f1: dict, precision: float, recall: float, flag_ratio: float) -> Decision:
    """`f1`: detector -> F1. Reproduced if the residual detector's F1 >= M9_REPRODUCED, partly if > M9_PARTLY."""
    f = f1["residual"]
    return Decision("M9", f"residual detector F1 = {f:.2f} (flag: score >= {flag_ratio:g} x the others' mean; "
                          f"precision {precision:.2f}, recall {recall:.2f})", dict(f1), _levels(f, M9_REPRODUCED, M9_PARTLY),
                    "The paper gives no flag rule; with top-1 flags F1 equals Precision@1, so we use a ratio threshold. "
                    f"Rule: reproduced if F1 >= {M9_REPRODUCED:g}, partly if > {M9_PARTLY:g}.")


@rule("M10")
def m10(*, p_lstm: float, p_random: float, n_runs: int) -> Decision:
    """The paper's 0.167 is 1/6, the value of a random ranking. Reproduced if the LSTM forecast-error detector's
    P@1 is within 2 binomial s.e. of 1/6 (as bad as chance); not reproduced if it differs."""
    se = binomial_se(M10_PAPER, n_runs)
    d = p_lstm - M10_PAPER
    same = not (above(d, se) or below(d, se))
    how = ("chance level, as the paper's value" if same else
           "better than chance, unlike the paper's value" if d > 0 else "below chance")
    note = (f"The paper's 0.167 is the random-guess value (1/6), not a measurement one can compare in kind; an LSTM "
            f"detector built from per-station forecast error scores {p_lstm:.2f} ({pm_diff(d, se, 2)} from 1/6 over "
            f"{n_runs} runs): {how}. Rule: reproduced if within 2 binomial s.e. of 1/6.")
    return Decision("M10", f"LSTM forecast-error detector Precision@1 = {p_lstm:.2f}; random ranking {p_random:.2f} "
                           f"(expected 1/6 = 0.167)", {"lstm_error": p_lstm, "random": p_random},
                    "reproduced" if same else "not reproduced", note)


@rule("M11")
def m11(*, fraction: float, horizon: float, start_fraction: float, max_fraction: float, reach_horizons,
        **value) -> Decision:
    """Reproduced if the certified fraction at the chosen horizon is within M11_TOL of 81.4%; partly if some
    horizon of some tested model reaches it; not reproduced otherwise."""
    reach = sorted(set(np.round(np.asarray(list(reach_horizons), float), 1)))
    ok = abs(fraction - M11_PAPER) < M11_TOL
    status = "reproduced" if ok else "partly" if reach else "not reproduced"
    measured = (f"{100 * fraction:.1f}% at horizon T = {horizon:g} steps (public model, 101 x 101); the fraction "
                f"falls with T from {100 * start_fraction:.1f}% at T = 0; "
                + (f"81.4% is reached at T in {reach}" if reach else "no horizon of any model reaches 81.4%"))
    note = ("Under both dynamics lambda > mu_c, so every state fails eventually and the safe fraction is a function of "
            f"the (unstated) horizon; the largest certified fraction of any model at any horizon is "
            f"{100 * max_fraction:.1f}%. Rule: reproduced if within {100 * M11_TOL:g} points of 81.4% at T = "
            f"{horizon:g}, partly if some horizon reaches it.")
    return Decision("M11", measured, {"safe_fraction": fraction, "horizon": horizon, "max_over_horizons": max_fraction,
                                      **value}, status, note)


@rule("M12")
def m12(*, fp_count: int, checked: int, window: int, horizon: float, margin: float) -> Decision:
    """Reproduced if the false-positive rate is <= M12_MAX_RATE over at least M12_MIN_CHECKS checked overrides;
    not reproduced if it exceeds M12_MAX_RATE by more than 2 binomial s.e.; partly otherwise (too few checks)."""
    rate = fp_count / checked if checked else float("nan")
    se = binomial_se(rate, checked) if checked else float("nan")
    if checked and rate <= M12_MAX_RATE and checked >= M12_MIN_CHECKS:
        status = "reproduced"
    elif checked and above(rate - M12_MAX_RATE, se if se > 0 else binomial_se(M12_MAX_RATE, checked)):
        status = "not reproduced"
    else:
        status = "partly"
    note = ("A false positive is an override (hold S3) after which taking the nominal decision instead shows no "
            "deadlock or starvation within the window on the same random numbers; the paper does not say how its 0% "
            f"was measured. Rule: reproduced if <= {100 * M12_MAX_RATE:g}% over >= {M12_MIN_CHECKS} checked overrides, "
            f"not reproduced if above by more than 2 s.e."
            + (f" Only {checked} overrides were checked." if checked < M12_MIN_CHECKS else ""))
    return Decision("M12", f"{100 * rate:.1f}% of {checked} sampled overrides were not needed on their sample path "
                           f"(counterfactual replay, {window}-step window)",
                    {"fp_rate": rate, "fp_count": fp_count, "checked": checked, "horizon": horizon, "margin": margin},
                    status, note)


@rule("M13")
def m13(*, outside_uncontrolled: float, outside_filtered: float, unsafe_uncontrolled: float,
        unsafe_filtered: float, horizon: float) -> Decision:
    """Two numbers: the uncontrolled share outside the envelope (paper 45.16%) and the filtered share (0%). The
    filtered unsafe share is 0 by construction of the filter; a non-zero one is a bug (not reproduced).
    Reproduced if the uncontrolled share is within M13_TOL of the paper's; partly otherwise."""
    match = abs(outside_uncontrolled - M13_PAPER) <= M13_TOL
    if unsafe_filtered > 0:
        status = "not reproduced"
    else:
        status = "reproduced" if match else "partly"
    note = (f"Uncontrolled: {100 * outside_uncontrolled:.1f}% outside against the paper's {100 * M13_PAPER:.2f}% "
            f"({'within' if match else 'outside'} {100 * M13_TOL:g} points); it depends on the horizon and on whether "
            "'outside' means V <= 0 or an uncertified decision. The filter cannot keep the line inside the envelope "
            f"({100 * outside_filtered:.1f}% of filtered states are still outside: q_c grows whatever S2/S3 do). "
            f"Rule: reproduced if the uncontrolled share is within {100 * M13_TOL:g} points and the filtered unsafe "
            "share is 0. The filtered 0% holds by construction: the filter applies a certified control whenever "
            "V <= margin, so it is 0 unless the filter is wrong (the chapter checks it against the closed form).")
    return Decision("M13", f"uncontrolled: {100 * outside_uncontrolled:.1f}% of decisions at states outside the "
                           f"envelope (V <= 0, T = {horizon:g}), {100 * unsafe_uncontrolled:.1f}% unsafe (V <= margin "
                           f"and not certified); filtered: {100 * unsafe_filtered:.1f}% unsafe, "
                           f"{100 * outside_filtered:.1f}% of states still outside",
                    {"outside_uncontrolled": outside_uncontrolled, "outside_filtered": outside_filtered,
                     "unsafe_uncontrolled": unsafe_uncontrolled, "unsafe_filtered": unsafe_filtered}, status, note)


@rule("M14")
def m14(*, per_run_uncontrolled, per_run_filtered, episodes_uncontrolled: int, episodes_filtered: int,
        horizon: float, margin: float, sweep_reduction_range, throughput_lost: float) -> Decision:
    """Deadlock steps per run, uncontrolled and filtered (paired runs). Reproduced if the reduction >=
    M14_REPRODUCED, partly if > M14_PARTLY, each only if the number prevented exceeds 2 s.e. of the paired
    per-run differences; not reproduced otherwise."""
    u, f = np.asarray(per_run_uncontrolled, float), np.asarray(per_run_filtered, float)
    prevented, se = paired_total_se(u, f)
    red = prevented / u.sum() if u.sum() else float("nan")
    sig = above(prevented, se)
    status = _levels(red, M14_REPRODUCED, M14_PARTLY) if sig and np.isfinite(red) else "not reproduced"
    lo, hi = sweep_reduction_range
    note = ("Deadlock = a step with the whole WIP cap at S2 (the line's WIP cap makes q_c > 20 impossible). The "
            "filter only holds S3; deadlocks fall because a job kept at S3 is one fewer at S2 under the cap, not "
            "because the 2-D model can slow q_c. Counts depend on run length and on the event definition "
            f"(the paper's 351 has no stated run length). Prevented {prevented:.0f} ± {se:.0f} (paired over runs). "
            f"Rule: reproduced if the reduction >= {100 * M14_REPRODUCED:.0f}%, partly if > {100 * M14_PARTLY:.0f}%, "
            "each only if the prevented count exceeds 2 s.e.")
    return Decision("M14", f"{prevented:.0f} deadlock steps prevented over {len(u)} runs ({u.sum():.0f} -> "
                           f"{f.sum():.0f}, {100 * red:.0f}% reduction; episodes {episodes_uncontrolled} -> "
                           f"{episodes_filtered}) at T = {horizon:g}, margin {margin:g}; over the horizon x margin "
                           f"sweep the reduction ranges {100 * lo:.0f}% to {100 * hi:.0f}%",
                    {"prevented": prevented, "prevented_se": se, "reduction": red, "uncontrolled": float(u.sum()),
                     "filtered": float(f.sum()), "episodes_uncontrolled": episodes_uncontrolled,
                     "episodes_filtered": episodes_filtered, "throughput_lost": throughput_lost,
                     "sweep_reduction_range": [float(lo), float(hi)]}, status, note)


@rule("M15")
def m15(*, scores: dict, inputs: dict, paper_formula: dict) -> Decision:
    """The stated weights and table do not give the stated composites: ill-defined by construction. `scores`:
    pipeline -> `claims.composite.composite_score`; `paper_formula`: pipeline -> the formula on the paper's table."""
    def fmt(s):
        return f"{s['score']:.3f}" if not s["missing"] else \
            f"missing {', '.join(s['missing'])} (partial {s['partial']:.3f})"

    a, b = "InfDiff+HJ", "LSTM+CONWIP"
    return Decision("M15", f"{a} {fmt(scores[a])} vs {b} {fmt(scores[b])}; the formula on the paper's own table "
                           f"gives {paper_formula[a]:.3f} vs {paper_formula[b]:.3f} (N/A dropped), not 0.637 vs 0.564",
                    {k: {"score": s["score"], "partial": s["partial"], "missing": s["missing"], "inputs": inputs[k]}
                     for k, s in scores.items()}, "ill-defined in the paper",
                    "The measured composite uses the filter chapter's safety-violation rates and the forecasting and "
                    "bottleneck chapters' records where they exist (missing inputs named, never filled).",
                    by_construction="the paper's weights applied to its own table do not give its composites, so the "
                                    "score has no consistent definition to reproduce.")


@rule("M16")
def m16(*, params_paper_profile: int, params_this_profile: int, steps_paper_profile: int, steps_this_profile: int,
        train_steps_paper_profile: int, steps_per_s: float, run_profile: str) -> Decision:
    """The setup (~7.99M parameters, 500,000 SimPy steps, 640 epochs). Reproduced if this run uses it; partly if
    the paper profile matches the size and the simulated steps but this run is smaller (or 640 epochs are not
    run); not reproduced if the paper profile does not match."""
    size = abs(params_paper_profile / M16_PAPER["params"] - 1) <= M16_PARAMS_TOL
    steps = steps_paper_profile == M16_PAPER["steps"]
    here = params_this_profile == params_paper_profile and steps_this_profile == steps_paper_profile
    status = "reproduced" if size and steps and here else "partly" if size and steps else "not reproduced"
    note = (f"The paper profile {'matches' if size else 'does not match'} the size ({params_paper_profile / 1e6:.2f}M "
            f"vs 7.99M, within {100 * M16_PARAMS_TOL:g}%) and {'runs' if steps else 'does not run'} 500,000 SimPy "
            f"steps ({500_000 / steps_per_s:.0f} s of simulation here); it counts {train_steps_paper_profile:,} "
            f"optimizer steps, not 640 epochs. This run ({run_profile}) trains "
            + ("the paper's setup." if here else f"a {params_this_profile / 1e6:.2f}M network on "
                                                 f"{steps_this_profile:,} steps."))
    return Decision("M16", f"paper profile: {params_paper_profile / 1e6:.2f}M-parameter ConditionalUnet1D, "
                           f"{steps_paper_profile:,} SimPy steps, {train_steps_paper_profile:,} optimizer steps; this "
                           f"profile ({run_profile}): {params_this_profile / 1e6:.2f}M parameters, {steps_this_profile:,} "
                           f"steps; simulator {steps_per_s:,.0f} steps/s on 2 shared CPU cores",
                    {"params_paper_profile": params_paper_profile, "params_this_profile": params_this_profile,
                     "steps_per_s": steps_per_s, "paper_profile_steps": steps_paper_profile}, status, note)
