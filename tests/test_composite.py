"""The composite score: a hand-computed example, missing inputs, range checks, the record reader."""
import json
import math

import pytest

from bkediff_minimal.claims.composite import PAPER_TABLE, WEIGHTS, composite_score, metrics_from_records


def test_weights_sum_to_one():
    assert sum(WEIGHTS.values()) == pytest.approx(1.0)


def test_hand_computed_example():
    # 0.25 (1 - 0.2) + 0.35 0.8 + 0.25 (1 - 0.1) + 0.15 0.5 = 0.2 + 0.28 + 0.225 + 0.075 = 0.78
    r = composite_score(rmse=0.2, starve=0.8, safety=0.1, p_at_1=0.5)
    assert r["score"] == pytest.approx(0.78)
    assert r["terms"]["starve"] == pytest.approx(0.28) and r["missing"] == []


def test_paper_table_through_the_paper_formula():
    # the formula applied to the paper's own table does not give the paper's composite (0.637)
    p = PAPER_TABLE["InfDiff+HJ"]
    r = composite_score(p["rmse"], p["starve"], p["safety"], p["p_at_1"])
    assert r["score"] == pytest.approx(0.25 * 0.876 + 0.35 + 0.25 + 0.15)
    assert abs(r["score"] - p["composite"]) > 0.3


def test_missing_inputs_are_never_filled():
    r = composite_score(rmse=None, starve=1.0, safety=0.0, p_at_1=float("nan"))
    assert math.isnan(r["score"]) and r["missing"] == ["rmse", "p_at_1"]
    assert r["partial"] == pytest.approx(0.35 + 0.25)
    with pytest.raises(ValueError, match="safety"):
        composite_score(0.1, 1.0, 1.5, 1.0)


def test_metrics_from_records(tmp_path):
    (tmp_path / "M4.json").write_text(json.dumps({"value": {"infdiff_nrmse": 0.12, "lstm_nrmse": 0.09},
                                                  "profile": "book"}))
    (tmp_path / "M5.json").write_text(json.dumps({"value": {"precision_infdiff": 0.5, "recall_infdiff": 0.9,
                                                            "recall_lstm": 0.7}}))
    (tmp_path / "M6.json").write_text(json.dumps({"value": 1.0, "profile": "book"}))
    (tmp_path / "M10.json").write_text(json.dumps({"value": {"lstm_p_at_1": 3.0}}))
    m = metrics_from_records(tmp_path)
    assert m["InfDiff+HJ"]["rmse"] == 0.12 and m["LSTM+CONWIP"]["rmse"] == 0.09
    assert m["InfDiff+HJ"]["p_at_1"] == 1.0 and m["LSTM+CONWIP"]["p_at_1"] is None
    assert m["rejected"] == {"LSTM+CONWIP.p_at_1": 3.0}
    assert m["InfDiff+HJ"]["starve"] == 0.9 and m["LSTM+CONWIP"]["starve"] == 0.7
    assert m["sources"]["M10"] is None and m["sources"]["M6"] == "book"


def test_metrics_from_records_reads_the_detector_chapter_format(tmp_path):
    # the bottleneck chapter records P@1 per detector; the residual detector is the InfDiff pipeline's
    (tmp_path / "M6.json").write_text(json.dumps({"value": {"residual": 0.9, "mean_queue": 1.0, "random": 0.12}}))
    (tmp_path / "M10.json").write_text(json.dumps({"value": {"lstm_error": 0.2, "random": 0.12}}))
    m = metrics_from_records(tmp_path)
    assert m["InfDiff+HJ"]["p_at_1"] == 0.9 and m["LSTM+CONWIP"]["p_at_1"] == 0.2
