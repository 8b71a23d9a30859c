"""The report reads every kind of claim record: the recorded experiment (results/<experiment>/claims), the recorded
book run (results/claims/book, what a clone answers with) and the live records, with each one's standing; the
recorded PushT claims are re-derived from the recorded files with today's rules."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from bkediff_minimal import claims, report
from bkediff_minimal.claims.records import RECORD_ENV, live_dir, read_records, recorded_dir
from bkediff_minimal.paths import repo_root, results_root

REPO_RESULTS = repo_root() / "results"


def _row(cid, profile="ci"):
    return {r["id"]: r for r in report.claims_table(profile)}[cid]


def test_report_reads_recorded_book_claims(monkeypatch):
    monkeypatch.setenv(RECORD_ENV, "book")
    d = claims.record("T4", max_rel_diff=1e-9, seeds=[0], profile="book", experiment="02_mercer_spectra")
    assert (recorded_dir("book") / "T4.json").exists() and (live_dir("book") / "T4.json").exists()
    shutil.rmtree(live_dir("book"))  # a clone: the recorded book run, no _artifacts
    row = _row("T4", "ci")
    assert row["measured"] == d.measured and row["decided"] == "reproduced" and row["status"] == "reproduced"
    assert row["source"] == "results/claims/book" and row["profile"] == "book" and row["seeds"] == "0"
    assert row["standing"] == "current" and "book (recorded)" in row["run"] and "current" in row["run"]
    for key in ("id", "claim", "paper", "measured", "run", "status", "note", "chapter"):
        assert key in row
    others = [r for r in report.claims_table("ci") if r["id"] != "T4"]
    assert all(r["status"] == "not yet measured" for r in others)


def test_a_changed_module_or_rule_makes_a_book_record_stale(monkeypatch):
    monkeypatch.setenv(RECORD_ENV, "book")
    kernels = ["bkediff_minimal.kernels"]
    claims.record("T8", max_abs_zero=0.0, min_abs_perturbed=1.0, profile="book", produced_by=kernels)
    path = recorded_dir("book") / "T8.json"
    rec = json.loads(path.read_text())
    rec["fingerprint"]["modules"]["bkediff_minimal.kernels"] = "0" * 16  # as if kernels had changed since
    path.write_text(json.dumps(rec))
    (live_dir("book") / "T8.json").unlink()  # a clone
    row = _row("T8", "book")
    assert row["standing"] == row["status"].split(" (")[1][:-1] and "bkediff_minimal.kernels" in row["standing"]
    assert row["decided"] == "reproduced" and row["status"].startswith("reproduced (stale: bkediff_minimal.kernels")
    # the live book record of the same claim, current, replaces the stale recorded one
    monkeypatch.setenv(RECORD_ENV, "")
    claims.record("T8", max_abs_zero=0.0, min_abs_perturbed=2.0, profile="book", produced_by=kernels)
    row = _row("T8", "book")
    assert row["source"] == "_artifacts/claims/book" and row["standing"] == "current"
    # a changed rule: the rule fingerprint names the rule's module
    path.unlink()
    live = live_dir("book") / "T8.json"
    rec = json.loads(live.read_text())
    rec["rule_fingerprint"]["modules"]["bkediff_minimal.claims.theory"] = "0" * 16
    live.write_text(json.dumps(rec))
    assert "bkediff_minimal.claims.theory" in _row("T8", "book")["standing"]


def test_recorded_experiment_wins_and_the_live_value_goes_to_the_note(monkeypatch):
    monkeypatch.setenv(RECORD_ENV, "book")
    claims.record("T2", z_max=1.0, corr_max=0.0, t_p=16, n_times=4, n_mc=2000, profile="book")
    claims.record("T2", z_max=2.0, corr_max=0.0, t_p=16, n_times=4, n_mc=2000, profile="ci")
    row = _row("T2", "ci")
    assert row["source"] == "results/claims/book" and "[live ci: max |z| = 2.00" in row["note"]
    claims.record_decisions([claims.decide("T2", z_max=3.0, corr_max=0.0, t_p=16, n_times=4, n_mc=2000)],
                            experiment="someexp", profile="full", recorded=True)
    row = _row("T2", "ci")
    assert row["source"] == "results/someexp" and row["profile"] == "full" and "max |z| = 3.00" in row["measured"]


def _copy_recorded_study(dst: Path) -> None:
    """The recorded study's files the claims are derived from (not its canary: the report's canary check is the
    subject of tests/test_recorded_canaries.py)."""
    src = REPO_RESULTS / "pusht"
    (dst / "pusht" / "weights").mkdir(parents=True)
    for f in ("summary.json", "curves.json", "episodes.npz", "provenance.json"):
        shutil.copyfile(src / f, dst / "pusht" / f)
    shutil.copyfile(src / "weights" / "weights.json", dst / "pusht" / "weights" / "weights.json")


@pytest.mark.skipif(not (REPO_RESULTS / "pusht" / "summary.json").exists(), reason="no recorded PushT study")
def test_rederive_recorded_pusht_claims_with_todays_rules():
    from bkediff_minimal.pusht.study_report import rederive_recorded_claims

    _copy_recorded_study(results_root())
    stale = results_root() / "pusht" / "claims" / "P99.json"
    stale.parent.mkdir()
    stale.write_text("{}")  # an earlier record the study no longer answers: removed
    ids = rederive_recorded_claims()
    assert not stale.exists()
    recs = read_records(results_root() / "pusht" / "claims")
    assert sorted(ids) == sorted(recs) and {"P1", "P2", "P8", "P9", "P12", "P13"} <= set(ids)
    p12 = recs["P12"]
    assert p12["measured"].index("max reward < 0.5") < p12["measured"].index("no success")
    assert abs(p12["value"]["paper_failure"]["auroc_within"] - 0.643) < 0.001
    assert abs(p12["value"]["paper_failure"]["fail_above"] - 0.27) < 0.005 and p12["status"] == "not reproduced"
    assert recs["P8"]["status"] == "not reproduced" and "opposite" in recs["P8"]["note"]
    assert recs["P9"]["status"] == "not reproduced" and "sd over 3 seeds" in recs["P9"]["measured"]
    assert "significantly below" in recs["P13"]["note"] and "not significant" not in recs["P13"]["note"]
    assert "0.366" in recs["P2"]["measured"] and "drift" in recs["P2"]["measured"]
    assert all(r["rule_fingerprint"] and r["profile"] == "full" and "Partial study" in r["note"] for r in recs.values())


@pytest.mark.skipif(not (REPO_RESULTS / "pusht" / "claims").exists(), reason="no recorded PushT claims")
def test_committed_pusht_claims_follow_todays_rules():
    """The committed results/pusht/claims were derived with the rules in the library now (else: python -m
    bkediff_minimal claims --recorded pusht)."""
    from bkediff_minimal.experiments.provenance import changed_modules, current_tree

    recs = read_records(REPO_RESULTS / "pusht" / "claims")
    for cid, r in recs.items():
        fp = r.get("rule_fingerprint")
        assert fp, f"{cid}: recorded without a rule fingerprint"
        assert not changed_modules(fp, current_tree().rehash(fp)), cid


@pytest.mark.skipif(not (REPO_RESULTS / "claims" / "book").exists(),
                    reason="no recorded book run yet (python -m bkediff_minimal claims --profile book --record)")
def test_a_clone_answers_every_claim():
    """The committed records (the recorded experiments' and the recorded book run's) answer all 40 ids."""
    have = set(read_records(REPO_RESULTS / "claims" / "book"))
    for folder in REPO_RESULTS.glob("*/claims"):
        if folder.parent.name != "claims":
            have |= set(read_records(folder))
    assert sorted(c.id for c in claims.load_claims() if c.id not in have) == []
    prov = json.loads((REPO_RESULTS / "claims" / "book" / "provenance.json").read_text())
    assert prov["profile"] == "book" and prov["commit"] and prov["chapters"]
    assert all("wall_s" in e and "claims" in e for e in prov["chapters"].values())


def test_records_say_where_they_are_from_and_timing_claims_show_both_machines(monkeypatch):
    from bkediff_minimal.experiments.machine import describe, machine_description

    monkeypatch.setenv(RECORD_ENV, "book")
    report.record("M8", "727 ms per window", status="reproduced", profile="book", experiment="conwip_detector")
    path = recorded_dir("book") / "M8.json"
    rec = json.loads(path.read_text())
    assert rec["machine"]["torch_isa"] and rec["config"] == {"profile": "book"} and rec["commit"]
    rec["machine"] = dict(rec["machine"], cpu="Intel(R) Xeon(R) Processor", torch_isa="AVX512")
    path.write_text(json.dumps(rec))
    (live_dir("book") / "M8.json").unlink()  # a clone: only the recorded time
    row = _row("M8", "book")
    assert "timed on Intel(R) Xeon(R) Processor, AVX512" in row["run"] and row["machine"].startswith("Intel")
    assert f"this machine: {describe(machine_description())}" in row["note"]
    # the reader's own run stands beside the recorded one, each with its machine
    monkeypatch.setenv(RECORD_ENV, "")
    report.record("M8", "1150 ms per window", status="partly", profile="book", experiment="conwip_detector")
    row = _row("M8", "book")
    assert row["measured"] == "727 ms per window" and "live book: 1150 ms per window" in row["note"]
    # a claim that is not a time says nothing of machines in its note
    claims.record("T4", max_rel_diff=1e-9, seeds=[0], profile="book", experiment="02_mercer_spectra")
    assert "machine" not in _row("T4", "book")["note"]


def test_a_chapter_record_that_reads_a_recorded_experiment_takes_its_standing(monkeypatch):
    monkeypatch.setenv(RECORD_ENV, "book")
    report.record("M3", "RMSE 1.17 vs 1.14", status="not reproduced", profile="book",
                  experiment="conwip_forecasters", produced_by=["bkediff_minimal.kernels"])
    (live_dir("book") / "M3.json").unlink()
    standings = {"current": "current", "verified": "verified (canary of conwip_forecasters, which it reads)"}
    for status, shown in standings.items():
        monkeypatch.setattr(report, "experiment_status", lambda name, s=status: {"status": s, "detail": "x"})
        assert _row("M3", "book")["standing"] == shown
    monkeypatch.setattr(report, "experiment_status",
                        lambda name: {"status": "stale", "detail": "canary stage 'train' differs"})
    row = _row("M3", "book")
    assert row["standing"].startswith("stale: reads results/conwip_forecasters, which is stale")


def test_an_unreadable_record_is_shown_as_such_and_the_report_exits_1(tmp_path):
    import os
    import subprocess
    import sys

    # the recorded book record of T4 is readable; the live one, the same id, is broken: the row says so and does
    # not fall back on the other record
    book, live = tmp_path / "results" / "claims" / "book", tmp_path / "artifacts" / "claims" / "book"
    for d in (book, live):
        d.mkdir(parents=True)
    shutil.copy(REPO_RESULTS / "claims" / "book" / "T4.json", book / "T4.json")
    (live / "T4.json").write_text("{ truncated")
    env = {k: v for k, v in os.environ.items() if not k.startswith("BKEDIFF_")}
    env.update(BKEDIFF_ARTIFACTS=str(tmp_path / "artifacts"), BKEDIFF_RESULTS=str(tmp_path / "results"),
               BKEDIFF_PROGRESS="0")
    r = subprocess.run([sys.executable, "-m", "bkediff_minimal", "report", "--profile", "book"], env=env,
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    t4 = [ln for ln in r.stdout.splitlines() if ln.strip().startswith("T4 ")]
    assert t4 and report.UNREADABLE in t4[0], t4
    assert r.stderr.strip().splitlines()[-1].startswith("error: 1 claim record(s) unreadable")


def test_a_vision_study_record_answers_beside_the_state_one(monkeypatch):
    """A recorded study of image observations (config obs = 'image') fills the row's 'images' cell of a PushT claim
    and never replaces the state study's answer."""
    stat = lambda m, n=3: {"mean": m, "sd": 0.01, "se": 0.006, "se_over": "seeds", "n": n, "values": [m] * n}  # noqa
    state = claims.decide("P1", cm=stat(0.4), mse=stat(0.9), protocol="300-step episodes, sampler ddim10-eta1",
                          seeds="state seeds")
    image = claims.decide("P1", cm=stat(0.7), mse=stat(0.6), protocol="300-step episodes, sampler ddim10-eta1",
                          seeds="image seeds")
    claims.record_decisions([state], experiment="pusht", profile="full", recorded=True, config={"plan": []})
    claims.record_decisions([image], experiment="pusht_vision", profile="full", recorded=True,
                            config={"obs": "image"})
    row = _row("P1", "ci")
    assert row["source"] == "results/pusht" and row["measured"] == state.measured
    assert row["images"].startswith(image.status) and image.measured in row["images"]
    assert "results/pusht_vision" in row["images"]
    assert "| images |" in report.render_markdown("ci", [row]).splitlines()[0]
    assert _row("T1", "ci")["images"] == ""  # only PushT rows have the column filled
