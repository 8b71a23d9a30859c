"""The theory claim rules (T1-T8, P14, M1) at their thresholds, and the registry they live in."""
from __future__ import annotations

import json

import pytest

from bkediff_minimal import claims
from bkediff_minimal.claims import theory
from bkediff_minimal.claims.records import load_claims


def _t1(slope):
    return claims.decide("T1", slope=slope, k_range=(40, 120), t_p=1025, k_cross=4,
                         slope_t16_all={"Nystrom": -3.04, "Gram": -3.06}, slope_t16_k2_15=-3.5)


def test_every_claim_id_has_one_rule():
    ids = [c.id for c in load_claims()]
    rules = claims.all_rules()
    assert sorted(rules) == sorted(ids) and len(ids) == 40
    assert all(rules[i].claim_id == i for i in ids)


def test_decision_rejects_unknown_status_and_states_construction():
    with pytest.raises(ValueError, match="status"):
        claims.Decision("T1", "x", None, "great", "")
    d = claims.Decision("T7", "x", None, "ill-defined in the paper", "Note.", by_construction="the reason.")
    assert d.full_note == "Note. Status by construction: the reason." and d.as_record()["by_construction"]


@pytest.mark.parametrize("slope, status", [(-3.24, "reproduced"), (-2.76, "reproduced"), (-3.26, "not reproduced"),
                                           (-2.74, "not reproduced"), (-4.0, "not reproduced")])
def test_t1_threshold(slope, status):
    d = _t1(slope)
    assert d.status == status
    assert ("the fit agrees" in d.note) == (abs(slope + 4) <= theory.T1_TOL)


@pytest.mark.parametrize("z, corr, status", [(4.99, 0.059, "reproduced"), (5.01, 0.0, "not reproduced"),
                                             (1.0, 0.061, "not reproduced")])
def test_t2_threshold(z, corr, status):
    d = claims.decide("T2", z_max=z, corr_max=corr, t_p=16, n_times=4, n_mc=10_000)  # corr bound 6/100
    assert d.status == status and ("within Monte Carlo error" in d.note) == (status == "reproduced")


def _grid(z, quad):
    return {16: dict(mc=1.0 + z * 0.01, se=0.01, sum_lam=1.0, integral=1.0 + quad),
            257: dict(mc=1.0, se=0.01, sum_lam=1.0, integral=1.0)}


@pytest.mark.parametrize("z, quad, status", [(4.49, 0.0, "reproduced"), (4.51, 0.0, "not reproduced"),
                                             (0.0, 0.9e-10, "reproduced"), (0.0, 1.1e-10, "not reproduced")])
def test_t3_threshold(z, quad, status):
    assert claims.decide("T3", by_grid=_grid(z, quad)).status == status


@pytest.mark.parametrize("rel, status", [(0.99e-6, "reproduced"), (1.01e-6, "not reproduced")])
def test_t4_threshold(rel, status):
    assert claims.decide("T4", max_rel_diff=rel).status == status


@pytest.mark.parametrize("flat, r, status", [({1: 1.0, 16: 16.0}, 3.99, "reproduced"),
                                             ({1: 1.0, 16: 16.0}, 4.01, "not reproduced"),
                                             ({1: 1.0, 16: 15.9}, 2.0, "not reproduced")])
def test_t5_threshold(flat, r, status):
    d = claims.decide("T5", flat=flat, r_matern=r, t_p=16)
    assert d.status == status and "by construction" in d.note


@pytest.mark.parametrize("white, colored_cm, colored_h1, status", [
    (0.51, 0.19, 0.0, "reproduced"),       # white diverges, colored bounded
    (0.51, 0.21, 0.19, "partly"),          # colored leaves H_C too, but its paths stay H^1
    (0.51, 0.9, 0.21, "not reproduced"),   # colored loses regularity as well
    (0.49, 0.0, 0.0, "not reproduced"),    # white does not diverge
])
def test_t6_thresholds(white, colored_cm, colored_h1, status):
    expo = {"white": {"cm": white, "h1": 1.9, "l2": 0.0}, "colored": {"cm": colored_cm, "h1": colored_h1, "l2": 0.0}}
    assert claims.decide("T6", exponents=expo, sizes=[17, 129], eps=0.1).status == status


@pytest.mark.parametrize("zero, pert, status", [(0.99e-6, 1.01e-3, "reproduced"), (1.01e-6, 1.0, "not reproduced"),
                                                (0.0, 0.99e-3, "not reproduced")])
def test_t8_thresholds(zero, pert, status):
    assert claims.decide("T8", max_abs_zero=zero, min_abs_perturbed=pert).status == status


def _conventions(**over):
    base = {"PushT": {"tr_nys": 1.0, "r_nys": 2.75, "tr_gram": 16.0, "r_gram": 2.88},
            "CONWIP": {"tr_nys": 2.0, "r_nys": 3.3, "tr_gram": 32.0, "r_gram": 3.4}}
    conv = {(g, k): dict(base[k]) for g in (theory.PROJECT_GRID, "seconds, 0.1 i", "steps, i") for k in base}
    conv[(theory.PROJECT_GRID, "CONWIP")].update(r_nys=3.2, r_gram=3.36)
    for key, vals in over.items():
        g, k = key.split("|")
        conv[(g, k)].update(vals)
    return conv


@pytest.mark.parametrize("over, status", [
    ({"seconds, 0.1 i|PushT": {"tr_nys": 2.84, "r_nys": 3.6}}, "reproduced"),   # one convention gives both
    ({"seconds, 0.1 i|PushT": {"tr_nys": 2.86, "r_nys": 3.6}}, "partly"),       # r_eff only (2.86 misses 2.8)
    ({"seconds, 0.1 i|PushT": {"r_nys": 3.49}}, "not reproduced"),              # r_eff 3.49 does not round to 4
])
def test_p14_rounding_thresholds(over, status):
    assert claims.decide("P14", conventions=_conventions(**over)).status == status


@pytest.mark.parametrize("over, status", [
    ({f"{theory.PROJECT_GRID}|CONWIP": {"r_gram": 2.94}}, "reproduced"),
    ({f"{theory.PROJECT_GRID}|CONWIP": {"r_gram": 2.96}}, "not reproduced"),
    ({"steps, i|CONWIP": {"r_nys": 2.86}}, "partly"),  # another grid rounds to 2.9
])
def test_m1_thresholds(over, status):
    d = claims.decide("M1", conventions=_conventions(**over))
    assert d.status == status
    assert "PushT" in d.note  # 2.9 is what the l = 0.3 Gram value (2.88) gives


def test_record_writes_the_rule_fingerprint(monkeypatch):
    monkeypatch.setenv("BKEDIFF_PROFILE", "ci")
    from bkediff_minimal.claims.records import live_dir

    d = claims.record("T4", max_rel_diff=1e-9, seeds=[3], experiment="02_mercer_spectra")
    rec = json.loads((live_dir("ci") / "T4.json").read_text())
    assert rec["status"] == d.status == "reproduced" and rec["seeds"] == [3]
    assert "bkediff_minimal.claims.theory" in rec["rule_fingerprint"]["modules"]
    assert "bkediff_minimal.claims.theory" in rec["fingerprint"]["modules"]
    assert not any(m.startswith("bkediff_minimal.report") for m in rec["fingerprint"]["modules"])
