"""``python -m bkediff_minimal claims``: chapters executed headless, their records written to results/claims/<profile>/
with provenance, and read back by the report."""
from __future__ import annotations

import json

import pytest

from bkediff_minimal import report
from bkediff_minimal.claims.records import read_records, recorded_dir
from bkediff_minimal.web import claims_run as run


def test_claim_chapters_in_book_order():
    ch = run.claim_chapters()
    assert ch[0] == "01_gaussian_measures" and ch[-1] == "23_hj_dispatch"
    assert ch.index("21_wip_forecasting") < ch.index("22_bottleneck_detection") < ch.index("23_hj_dispatch")
    assert "90_report" not in ch and "13_pusht_cm_failure" not in ch
    assert set(ch) == set(report.CHAPTER_OF.values())
    with pytest.raises(ValueError, match="record no claim"):
        run.run_chapters("ci", ["13_pusht_cm_failure"])


def test_run_a_chapter_and_record_it(monkeypatch, capsys):
    monkeypatch.setenv("BKEDIFF_PROFILE", "ci")
    from bkediff_minimal.cli import main

    assert main(["claims", "--profile", "ci", "--record", "--chapters", "03_ou_modes"]) == 0
    out = capsys.readouterr().out
    assert "T2" in out and "1 claims from 1 chapters" in out
    recs = read_records(recorded_dir("ci"))
    assert list(recs) == ["T2"] and recs["T2"]["profile"] == "ci" and recs["T2"]["fingerprint"]["modules"]
    assert recs["T2"]["rule_fingerprint"]["modules"]
    prov = json.loads((recorded_dir("ci") / "provenance.json").read_text())
    entry = prov["chapters"]["03_ou_modes"]
    assert entry["claims"] == ["T2"] and entry["wall_s"] > 0 and "error" not in entry
    assert prov["profile"] == "ci" and prov["commit"] and prov["machine"]["cores"] and prov["complete"] is False
    row = {r["id"]: r for r in report.claims_table("ci")}["T2"]
    assert row["source"] == "results/claims/ci" or row["source"] == "_artifacts/claims/ci"
    assert row["decided"] == recs["T2"]["status"] and row["standing"] == "current"
