"""The manufacturing claim rules (M2-M16) at their thresholds, with the uncertainty cases."""
from __future__ import annotations

import numpy as np
import pytest

from bkediff_minimal import claims
from bkediff_minimal.claims import manufacturing as mf
from bkediff_minimal.claims.composite import metrics_from_records
from bkediff_minimal.claims.stats import block_rmse_difference, ratio_se


@pytest.mark.parametrize("eps, vacuous", [(0.2501, True), (0.2499, False)])
def test_m2_ill_defined_by_construction(eps, vacuous):
    d = claims.decide("M2", eps=eps, train_steps=100, params=1000)
    assert d.status == "ill-defined in the paper" and d.by_construction
    assert ("vacuous" in d.measured) is vacuous


@pytest.mark.parametrize("inf, lstm, se, status, words", [
    (0.79, 1.0, 0.02, "reproduced", "lower by 21.0%"),
    (0.81, 1.0, 0.02, "partly", "lower by 19.0%"),
    (0.97, 1.0, 0.02, "not reproduced", "do not differ"),   # -0.03 within 2 x 0.02
    (2.9, 1.15, 0.13, "not reproduced", "the LSTM"),
])
def test_m3(inf, lstm, se, status, words):
    d = claims.decide("M3", rmse_infdiff=inf, rmse_lstm=lstm, se_diff=se, rmse_colored_mse=1.2, rmse_persistence=1.4,
                      rmse_train_mean=1.2, rmse_literal=inf, variant="cm")
    assert d.status == status and words in d.note
    assert "literal" not in d.measured and d.value["variant"] == "cm"


def test_m3_names_the_literal_method_beside_the_variant_chosen_on_validation():
    d = claims.decide("M3", rmse_infdiff=1.17, rmse_lstm=1.14, se_diff=0.02, rmse_colored_mse=1.2,
                      rmse_persistence=1.5, rmse_train_mean=1.3, rmse_literal=2.9, variant="cm-xi")
    assert "InfDiff (cm-xi) RMSE 1.170" in d.measured and "literal CM (eta) 2.900" in d.measured
    assert "chosen on validation" in d.note and d.value["literal"] == 2.9


@pytest.mark.parametrize("inf, lstm, se, status", [
    (0.124, 0.092, 0.001, "reproduced"),                  # the paper's ratio 1.35
    (0.092 * 1.348 * 1.24, 0.092, 0.001, "reproduced"),
    (0.092 * 1.348 * 1.26, 0.092, 0.001, "partly"),       # higher, but the gap too large
    (0.093, 0.092, 0.001, "not reproduced"),              # within 2 s.e.
    (0.080, 0.092, 0.001, "not reproduced"),
])
def test_m4(inf, lstm, se, status):
    d = claims.decide("M4", nrmse_infdiff=inf, nrmse_lstm=lstm, se_diff=se, over_std_infdiff=0.5, over_std_lstm=0.2)
    assert d.status == status and "by construction" in d.note


def test_m4_to_m10_values_keep_the_keys_the_composite_reads(tmp_path):
    import json

    recs = {"M4": claims.decide("M4", nrmse_infdiff=0.15, nrmse_lstm=0.06, se_diff=0.001, over_std_infdiff=0.5,
                                over_std_lstm=0.2),
            "M5": claims.decide("M5", run=5, recall_infdiff=0.75, precision_infdiff=0.25, recall_lstm=0.1,
                                literal_base_rate=0.83, literal_recall_infdiff=0.99, literal_recall_always=1.0),
            "M6": claims.decide("M6", p_at_1={"residual": 0.9, "mean_queue": 1.0, "random": 0.2}, n_runs=100,
                                follow_run=[1], follow_train=[0, 1]),
            "M10": claims.decide("M10", p_lstm=0.3, p_random=0.15, n_runs=100)}
    for cid, d in recs.items():
        (tmp_path / f"{cid}.json").write_text(json.dumps({"id": cid, "value": d.value, "profile": "ci"}))
    got = metrics_from_records(tmp_path)
    assert got["InfDiff+HJ"] == {"rmse": 0.15, "starve": 0.75, "p_at_1": 0.9}
    assert got["LSTM+CONWIP"] == {"rmse": 0.06, "starve": 0.1, "p_at_1": 0.3}


@pytest.mark.parametrize("base_rate, trivial", [(0.8, True), (0.79, False)])
def test_m5_ill_defined_by_construction(base_rate, trivial):
    d = claims.decide("M5", run=5, recall_infdiff=0.7, precision_infdiff=0.3, recall_lstm=0.0,
                      literal_base_rate=base_rate, literal_recall_infdiff=0.99, literal_recall_always=1.0)
    assert d.status == "ill-defined in the paper" and d.by_construction and ("trivial" in d.note) is trivial


@pytest.mark.parametrize("p, status", [(0.95, "reproduced"), (0.94, "partly"), (0.51, "partly"),
                                       (0.50, "not reproduced")])
def test_m6(p, status):
    d = claims.decide("M6", p_at_1={"residual": p, "mean_queue": 1.0, "random": 0.17}, n_runs=100, follow_run=[1],
                      follow_train=[0, 1, 2])
    assert d.status == status and "mean queue alone" in d.note


def _scores(snr, noise, n=100, seed=0):
    rng = np.random.default_rng(seed)
    sc = np.abs(1.0 + noise * rng.standard_normal((n, 6)))
    sc[:, 1] *= snr / sc[:, 1].mean() * np.delete(sc, 1, axis=1).mean()
    return sc


@pytest.mark.parametrize("snr, noise, status", [
    (10.01, 0.05, "reproduced"), (9.99, 0.05, "partly"), (5.01, 0.05, "partly"), (4.99, 0.05, "not reproduced"),
    (1.5, 0.05, "not reproduced"),
])
def test_m7(snr, noise, status):
    sc = _scores(snr, noise)
    r, se = ratio_se(sc[:, 1], np.delete(sc, 1, axis=1).mean(1))
    assert abs(r - snr) < 1e-9
    d = claims.decide("M7", residual_scores=sc, queue_scores=_scores(16.8, 0.05, seed=1), bottleneck=1)
    assert d.status == status, (r, se)
    assert f"{snr:.2f}" in d.measured or f"{r:.2f}" in d.measured


def test_m7_an_snr_within_two_standard_errors_of_one_is_none():
    sc = np.ones((3, 6))
    sc[:, 1] = [0.5, 0.5, 17.0]  # SNR 6 on average, s.e. 5.5 over the three runs
    d = claims.decide("M7", residual_scores=sc, queue_scores=_scores(16.8, 0.05), bottleneck=1)
    assert abs(d.value["snr"] - 6.0) < 1e-12 and d.status == "not reproduced" and "does not stand out" in d.note


def test_m7_note_follows_the_value():
    far = claims.decide("M7", residual_scores=_scores(1.5, 0.05), queue_scores=_scores(16.8, 0.05), bottleneck=1)
    near = claims.decide("M7", residual_scores=_scores(12.0, 0.05), queue_scores=_scores(1.2, 0.05), bottleneck=1)
    assert far.note != near.note
    assert "9x below" in far.note and "mean queue gives more" in far.note
    assert "mean queue gives more" not in near.note and "x below" in near.note


@pytest.mark.parametrize("paper_s, paper_params, device, status", [
    (0.99, 8_226_046, "cpu", "reproduced"),        # the paper's size meets 1 s on a CPU thread
    (2.70, 8_226_046, "cpu", "partly"),            # it does not; the GPU is not measured
    (2.70, 8_226_046, "gpu", "not reproduced"),
    (0.50, 5_900_000, "cpu", "partly"),            # 26% below 7.99M: not the paper's network
    (None, None, "cpu", "partly"),                 # only the small network: never reproduced
])
def test_m8(paper_s, paper_params, device, status):
    d = claims.decide("M8", latency_s=0.2, latency_exact_s=0.3, params=97_238, probes=8, n_s=2, device=device,
                      paper_size_latency_s=paper_s, paper_size_params=paper_params)
    assert d.status == status


@pytest.mark.parametrize("f1, status", [(0.95, "reproduced"), (0.94, "partly"), (0.5, "not reproduced")])
def test_m9(f1, status):
    assert claims.decide("M9", f1={"residual": f1}, precision=f1, recall=f1, flag_ratio=2.0).status == status


@pytest.mark.parametrize("p, n, status", [(0.167, 100, "reproduced"), (0.24, 100, "reproduced"),
                                          (0.25, 100, "not reproduced"), (0.095, 100, "reproduced"),
                                          (0.08, 100, "not reproduced"), (0.25, 4, "reproduced")])
def test_m10_chance_level_within_two_standard_errors(p, n, status):
    # 2 x sqrt(1/6 x 5/6 / 100) = 0.0745
    assert claims.decide("M10", p_lstm=p, p_random=0.17, n_runs=n).status == status


@pytest.mark.parametrize("f, reach, status", [(0.8049, [], "reproduced"), (0.8039, [], "not reproduced"),
                                              (0.60, [0.0, 2.0], "partly")])
def test_m11(f, reach, status):
    d = claims.decide("M11", fraction=f, horizon=16, start_fraction=0.753, max_fraction=0.753, reach_horizons=reach)
    assert d.status == status


@pytest.mark.parametrize("fp, n, status", [(0, 100, "reproduced"), (1, 100, "reproduced"), (0, 99, "partly"),
                                           (2, 100, "partly"), (10, 100, "not reproduced"), (0, 0, "partly")])
def test_m12(fp, n, status):
    assert claims.decide("M12", fp_count=fp, checked=n, window=16, horizon=16, margin=0.5).status == status


@pytest.mark.parametrize("outside, unsafe_f, status", [(0.4516 + 0.049, 0.0, "reproduced"),
                                                       (0.4516 - 0.051, 0.0, "partly"),
                                                       (0.4516, 0.001, "not reproduced")])
def test_m13(outside, unsafe_f, status):
    d = claims.decide("M13", outside_uncontrolled=outside, outside_filtered=0.6, unsafe_uncontrolled=0.5,
                      unsafe_filtered=unsafe_f, horizon=16)
    assert d.status == status and "by construction" in d.note


def _m14(reduction, n=100, spread=0.0, seed=0):
    rng = np.random.default_rng(seed)
    u = np.full(n, 10.0) + spread * rng.standard_normal(n)
    return claims.decide("M14", per_run_uncontrolled=u, per_run_filtered=u * (1 - reduction) + spread *
                         rng.standard_normal(n), episodes_uncontrolled=50, episodes_filtered=5, horizon=16,
                         margin=0.5, sweep_reduction_range=(0.6, 0.9), throughput_lost=0.001)


@pytest.mark.parametrize("reduction, status", [(0.901, "reproduced"), (0.899, "partly"), (0.301, "partly"),
                                               (0.299, "not reproduced")])
def test_m14(reduction, status):
    assert _m14(reduction, spread=0.01).status == status


def test_m14_a_reduction_within_two_standard_errors_is_none():
    assert _m14(0.5, n=4, spread=20.0).status == "not reproduced"


def test_m15_ill_defined_by_construction():
    s = {"score": 0.7, "partial": 0.7, "missing": []}
    d = claims.decide("M15", scores={"InfDiff+HJ": s, "LSTM+CONWIP": s}, inputs={"InfDiff+HJ": {}, "LSTM+CONWIP": {}},
                      paper_formula={"InfDiff+HJ": 0.97, "LSTM+CONWIP": 0.6})
    assert d.status == "ill-defined in the paper" and d.by_construction


@pytest.mark.parametrize("params, steps, here, status", [
    (8_226_046, 500_000, False, "partly"), (8_226_046, 500_000, True, "reproduced"),
    (8_500_000, 500_000, False, "not reproduced"), (8_226_046, 400_000, False, "not reproduced")])
def test_m16(params, steps, here, status):
    d = claims.decide("M16", params_paper_profile=params, params_this_profile=params if here else 97_238,
                      steps_paper_profile=steps, steps_this_profile=steps if here else 4000,
                      train_steps_paper_profile=200_000, steps_per_s=18_000, run_profile="book")
    assert d.status == status


def test_block_rmse_difference_standard_error():
    rng = np.random.default_rng(0)
    truth = rng.standard_normal((400, 16, 6))
    a, b = truth + 0.5 * rng.standard_normal(truth.shape), truth + 0.5 * rng.standard_normal(truth.shape)
    same = block_rmse_difference(a, b, truth)
    assert abs(same["rmse_a"] - np.sqrt(np.mean((a - truth) ** 2))) < 1e-12
    assert abs(same["diff"]) < 2 * same["se"]  # two equally good forecasts: no difference
    worse = block_rmse_difference(truth + 0.7 * rng.standard_normal(truth.shape), b, truth)
    assert worse["diff"] > 2 * worse["se"]
    assert mf.M3_MIN_GAIN == 0.20
