"""The PushT claim rules (P1-P13, P15, P16) at their thresholds, with the uncertainty cases: a difference within two
standard errors is never called a difference."""
from __future__ import annotations

import pytest

from bkediff_minimal import claims
from bkediff_minimal.claims import pusht


def st(mean, se=0.01, n=3):
    """A stat as `arm_metric` returns it (sd = se sqrt(n))."""
    return {"mean": mean, "sd": se * n ** 0.5 if n > 1 else float("nan"), "se": se,
            "se_over": "seeds" if n > 1 else "episodes", "n": n, "values": [mean] * n}


@pytest.mark.parametrize("cm, mse, se, xi, status", [
    (0.90, 0.80, 0.02, None, "reproduced"),       # +0.10 > 2 x 0.028 and > 5% of 0.80
    (0.83, 0.80, 0.005, None, "partly"),          # significant but 3.75% < 5%
    (0.85, 0.80, 0.02, None, "not reproduced"),   # +0.05 < 2 x 0.028: not a difference
    (0.70, 0.80, 0.02, 0.90, "partly"),           # only the xi arm beats MSE
    (0.70, 0.80, 0.02, 0.85, "not reproduced"),   # xi's +0.05 is within 2 s.e.
])
def test_p1(cm, mse, se, xi, status):
    d = claims.decide("P1", cm=st(cm, se), mse=st(mse, se), xi=None if xi is None else st(xi, se), protocol="x")
    assert d.status == status


def pair(lo, hi, n=200):
    return {"mean": (lo + hi) / 2, "lo": lo, "hi": hi, "n": n, "level": 0.95}


@pytest.mark.parametrize("cm, paired, status, words", [
    # the study says CM is clearly below MSE; the protocol agrees on both conventions
    (0.40, {"dp": pair(-0.44, -0.35), "gym": pair(-0.43, -0.34)}, "not reproduced", "(lower) agrees"),
    # no gain in either reading (an interval containing 0 is no difference): the verdicts agree
    (0.40, {"dp": pair(-0.44, -0.35), "gym": pair(-0.10, 0.001)}, "not reproduced", "(mixed) agrees"),
    (0.40, {"dp": pair(-0.05, 0.001), "gym": pair(-0.04, 0.002)}, "not reproduced", "(no difference) agrees"),
    # the protocol finds a gain the study does not: partly
    (0.80, {"dp": pair(0.001, 0.08), "gym": pair(0.01, 0.09)}, "partly", "contradicts"),
    # the study reproduces, the protocol finds no difference (interval just containing 0): partly
    (0.90, {"dp": pair(-0.001, 0.08)}, "partly", "contradicts"),
    (0.90, {"dp": pair(0.001, 0.08)}, "reproduced", "(higher) agrees"),  # just above 0
])
def test_p1_with_the_protocols_paired_reading(cm, paired, status, words):
    d = claims.decide("P1", cm=st(cm, 0.02), mse=st(0.80, 0.02), protocol="x", paired=paired)
    assert d.status == status and words in d.note
    assert "bootstrap interval" in d.measured and all(f"{c}: " in d.measured for c in paired)


def test_p1_names_the_seeds_each_arm_is_pooled_over():
    pooled = {c: {**pair(-0.52, -0.36), "seeds_a": [0, 1, 2], "seeds_b": [0, 1, 2]} for c in ("dp", "gym")}
    d = claims.decide("P1", cm=st(0.42, 0.05), mse=st(0.90, 0.02), protocol="x", paired=pooled)
    assert "CM seeds 0,1,2 vs MSE seeds 0,1,2, each arm pooled" in d.measured
    assert "two-level (seeds, episodes) bootstrap" in d.measured and "(lower) agrees" in d.note


def test_p10_with_the_protocols_paired_reading():
    lower = {"dp": pair(-0.70, -0.58), "gym": pair(-0.71, -0.59)}
    d = claims.decide("P10", cm=st(0.02, 0.02), mse=st(0.70, 0.02), area_cm=0.0, area_mse=0.3, steps=300,
                      paired=lower)
    assert d.status == "not reproduced" and "(lower) agrees" in d.note
    d = claims.decide("P10", cm=st(0.62, 0.02), mse=st(0.51, 0.02), area_cm=0.3, area_mse=0.2, steps=300,
                      paired={"dp": pair(-0.01, 0.05)})
    assert d.status == "partly" and "contradicts" in d.note


def test_p2_is_ill_defined_and_gives_both_mse_arms_and_the_drift():
    d = claims.decide("P2", colored_mse=st(0.432, 0.018, 1), white_mse=st(0.366, 0.002), drift_colored_mse=st(0.23),
                      drift_white_mse=st(0.19))
    assert d.status == "ill-defined in the paper" and d.by_construction
    assert "0.366" in d.measured and "white noise, MSE loss" in d.measured and "drift" in d.measured


@pytest.mark.parametrize("cid, alpha", [("P3", 0.15), ("P4", 0.25), ("P5", 0.5), ("P6", 1.0)])
def test_p3_p6_residual_change(cid, alpha):
    base = st(0.34, 0.01)
    prel = pusht.P_RESIDUAL_PAPER[alpha] / 0.34 - 1
    at = lambda rel, se=0.001: claims.decide(cid, residual=st(0.34 * (1 + rel), se), base=base)  # noqa: E731
    assert at(prel).status == "reproduced"
    assert at(prel * 1.49).status == "reproduced" and at(prel * 0.51).status == "reproduced"
    assert at(prel * 1.51).status == "partly" and at(prel * 0.49).status == "partly"
    # the same relative change, but within 2 s.e. of alpha = 0: no difference, so not reproduced
    assert claims.decide(cid, residual=st(0.34 * (1 + prel), 0.34 * abs(prel)), base=st(0.34, 0.01)).status == \
        "not reproduced"
    assert at(+0.2).status == "not reproduced"


@pytest.mark.parametrize("means, status", [
    ([0.40, 0.35, 0.30, 0.25, 0.20], "reproduced"),
    ([0.40, 0.35, 0.36, 0.25, 0.20], "partly"),          # one inversion: rho = -0.9
    ([0.40, 0.30, 0.35, 0.36, 0.20], "not reproduced"),  # rho = -0.6
])
def test_p7(means, status):
    alphas = [0.0, 0.15, 0.25, 0.5, 1.0]
    d = claims.decide("P7", alphas=alphas, residuals={a: st(m) for a, m in zip(alphas, means)})
    assert d.status == status


@pytest.mark.parametrize("others, status", [(0.099, "reproduced"), (0.101, "not reproduced")])
def test_p16_sharpness_threshold(others, status):
    # 0.25 -> 0.5 falls with slope -0.2 per unit alpha; every other interval with slope -others: sharp only if
    # 0.2 > 2 x others
    alphas = [0.0, 0.25, 0.5, 0.75, 1.0]
    s = others * 0.25
    means = [0.5, 0.5 - s, 0.5 - s - 0.05, 0.5 - 2 * s - 0.05, 0.5 - 3 * s - 0.05]
    assert claims.decide("P16", alphas=alphas, residual_means=means).status == status
    rising = [1 - m for m in means]  # the same shape rising: sharp near 0.5, not the paper's direction
    assert claims.decide("P16", alphas=alphas, residual_means=rising).status == \
        ("partly" if status == "reproduced" else "not reproduced")


@pytest.mark.parametrize("cm, mse, se, status, words", [
    (0.029, 0.060, 0.001, "reproduced", "lower than MSE's"),         # -52%, the paper's
    (0.045, 0.060, 0.001, "partly", "lower than MSE's"),             # -25%: direction only (within half: -26..-78%)
    (0.056, 0.0135, 0.002, "not reproduced", "opposite"),           # the recorded study: CM higher
    (0.058, 0.060, 0.002, "not reproduced", "not different"),       # within 2 s.e.
])
def test_p8(cm, mse, se, status, words):
    d = claims.decide("P8", train_cm=st(cm, se), train_mse=st(mse, se), val_cm=st(0.05), val_mse=st(0.025))
    assert d.status == status and words in d.note and "they compare" in d.note


def _readings(sd, se, rel=0.02):
    return {"sd": st(sd, se), "abs": st(0.001, 0.0001), "rel": st(rel, 0.001)}


@pytest.mark.parametrize("mse_sd, cm_sd, se, status, words", [
    (0.0040, 0.0010, 0.0005, "reproduced", "larger than CM's"),
    (0.0020, 0.0010, 0.0005, "not reproduced", "not different"),       # +0.001 < 2 x 0.0007
    (0.0006, 0.0036, 0.0001, "not reproduced", "opposite"),             # the recorded study
])
def test_p9_decided_on_the_variance_with_the_seed_spread(mse_sd, cm_sd, se, status, words):
    d = claims.decide("P9", mse=_readings(mse_sd, se, rel=0.027), cm=_readings(cm_sd, se, rel=0.0146))
    assert d.status == status and words in d.note
    assert "relative" in d.measured and "absolute" in d.measured  # the other readings beside it


@pytest.mark.parametrize("cm, mse, se, status", [(0.62, 0.51, 0.02, "reproduced"), (0.56, 0.51, 0.02, "not reproduced"),
                                                 (0.02, 0.70, 0.02, "not reproduced")])
def test_p10(cm, mse, se, status):
    d = claims.decide("P10", cm=st(cm, se), mse=st(mse, se), area_cm=0.3, area_mse=0.2, steps=300)
    assert d.status == status


@pytest.mark.parametrize("gains, ses, status", [
    ([0.01, 0.02, 0.03, 0.10], [0.02] * 4, "reproduced"),
    ([0.01, 0.02, 0.03, 0.10], [0.02, 0.02, 0.02, 0.051], "not reproduced"),  # largest, but within 2 s.e.
    ([0.01, 0.20, 0.03, 0.10], [0.02] * 4, "not reproduced"),               # not the largest
])
def test_p11(gains, ses, status):
    assert claims.decide("P11", edges=[0, 100, 200, 300, 400], gains=gains, ses=ses).status == status


def _p12(auc, se=0.02, fail_above=0.97, succeed_below=0.95, n_below=10):
    return {"auroc_within": auc, "auroc_within_se": se, "auroc_pooled": auc, "n_arms_within": 3, "n_above": 100,
            "fail_above": fail_above, "n_below": n_below, "succeed_below": succeed_below}


@pytest.mark.parametrize("reading, status", [
    (_p12(0.80), "reproduced"),
    (_p12(0.79), "partly"),
    (_p12(0.80, fail_above=0.94), "partly"),          # the paper's thresholds fail on our scale
    (_p12(0.651), "partly"),
    (_p12(0.649), "not reproduced"),
    (_p12(0.66, se=0.09), "not reproduced"),          # >= 0.65 but within 2 s.e. of chance
    (_p12(0.643, fail_above=0.27, n_below=0), "not reproduced"),  # the recorded study, paper's failure
])
def test_p12(reading, status):
    d = claims.decide("P12", paper=reading, no_success=_p12(0.651), n=650)
    assert d.status == status
    assert d.measured.index("max reward < 0.5") < d.measured.index("no success")  # the paper's reading first


@pytest.mark.parametrize("cm, mixed, status, words", [
    (0.418, {0.5: 0.851, 0.75: 0.691}, "not reproduced", "significantly below"),   # the recorded study
    (0.92, {0.5: 0.95}, "not reproduced", "within 2 s.e."),                          # no significant gain
    (1.00, {0.5: 0.99, 0.75: 0.99}, "reproduced", ""),                               # > 80% of the gain
    (1.00, {0.5: 0.90, 0.75: 0.99}, "not reproduced", ""),                           # 50%: short by > 2 s.e.
    (1.00, {0.5: 0.96, 0.75: 0.99}, "partly", ""),                                   # 70%: short within 2 s.e.
])
def test_p13(cm, mixed, status, words):
    d = claims.decide("P13", mse=st(0.90 if cm > 0.5 else 0.908, 0.02), cm=st(cm, 0.02),
                      mixed={a: st(v, 0.02, 1) for a, v in mixed.items()})
    assert d.status == status and words in d.note
    assert "not significant" not in d.note


@pytest.mark.parametrize("params, lr, image, seeds, t_p, status", [
    (8_000_000, 1e-4, True, {"white-mse": 5, "colored-cm": 5}, 16, "reproduced"),
    (8_000_000, 1e-4, True, {"white-mse": 5, "colored-cm": 4}, 16, "partly"),  # seeds counted over finished units
    (1_044_162, 1e-3, False, {"white-mse": 3, "colored-cm": 3}, 16, "partly"),
    (8_000_000, 1e-4, True, {"white-mse": 5, "colored-cm": 5}, 32, "not reproduced"),
    (10_100_000, 1e-4, True, {"white-mse": 5, "colored-cm": 5}, 16, "partly"),  # 26% off "~8M"
])
def test_p15(params, lr, image, seeds, t_p, status):
    d = claims.decide("P15", params=params, paper_profile_params=8_036_314, lr=lr, paper_profile_lr=1e-4, t_p=t_p,
                      seeds_finished={**seeds, "colored-cm-xi": 1}, image_features=image,
                      headline_arms=("white-mse", "colored-cm"))
    assert d.status == status
    assert "colored-cm-xi 1" in d.measured
