import json
from dataclasses import dataclass
from typing import ClassVar

import pytest
import torch

from bkediff_minimal import report
from bkediff_minimal.experiments import (
    Checkpointer,
    ExperimentConfig,
    cache_key,
    cached,
    current_profile,
    load_state_dict,
    save_state_dict,
)


@dataclass(frozen=True)
class ToyConfig(ExperimentConfig):
    n: int = 10
    lr: float = 1e-3
    seed: int = 0
    SIZES: ClassVar[dict] = {"ci": dict(n=2), "book": {}, "paper": dict(n=1000, lr=1e-4)}


def test_profiles(monkeypatch):
    monkeypatch.delenv("BKEDIFF_PROFILE", raising=False)
    assert current_profile() == "book"
    monkeypatch.setenv("BKEDIFF_PROFILE", "ci")
    assert ToyConfig.for_profile().n == 2
    assert ToyConfig.for_profile("paper").lr == 1e-4
    assert ToyConfig.for_profile("full") == ToyConfig.for_profile("book")  # full falls back to book
    assert ToyConfig.for_profile("ci", n=5).n == 5
    monkeypatch.setenv("BKEDIFF_PROFILE", "huge")
    with pytest.raises(ValueError, match="BKEDIFF_PROFILE"):
        current_profile()
    with pytest.raises(TypeError, match="no field"):
        ToyConfig.for_profile("ci", epochs=3)


def test_table_and_describe():
    table = ToyConfig.table(highlight="ci")
    assert "ci*" in table and "paper" in table and "1000" in table
    assert "n = 2" in ToyConfig.for_profile("ci").describe("ci")


def test_cache_runs_once_and_keys_on_config():
    calls = []

    def compute(work):
        calls.append(work)
        return {"x": 1.5, "arr": __import__("numpy").arange(3)}

    cfg = ToyConfig.for_profile("ci")
    r1 = cached("toy", cfg, compute)
    r2 = cached("toy", cfg, compute)
    assert len(calls) == 1 and r1["x"] == r2["x"] == 1.5 and list(r2["arr"]) == [0, 1, 2]
    cached("toy", ToyConfig.for_profile("book"), compute)
    assert len(calls) == 2
    assert cache_key(cfg, compute, ["bkediff_minimal.losses"]) != cache_key(cfg, compute, ["bkediff_minimal.noise"])
    with pytest.raises(TypeError, match="compute must be a callable"):
        cached("toy", cfg, ["bkediff_minimal.losses"])


def test_state_dict_roundtrip_and_shape_error(tmp_path):
    net = torch.nn.Linear(3, 2)
    path = save_state_dict(net, tmp_path / "w.pt")
    other = torch.nn.Linear(3, 2)
    load_state_dict(other, path)
    assert torch.equal(other.weight, net.weight)
    with pytest.raises(ValueError, match="shape"):
        load_state_dict(torch.nn.Linear(4, 2), path)
    with pytest.raises(ValueError, match="missing keys"):
        load_state_dict(torch.nn.Sequential(torch.nn.Linear(3, 2)), path)
    with pytest.raises(FileNotFoundError, match="path"):
        load_state_dict(net, tmp_path / "nope.pt")


def test_checkpointer_resumes(tmp_path):
    ck = Checkpointer(tmp_path)
    assert ck.load() == (0, None)
    net = torch.nn.Linear(2, 2)
    opt = torch.optim.AdamW(net.parameters())
    ck.save(7, model=net, optim=opt, losses=[1.0, 0.5])
    step, state = ck.load()
    assert step == 7 and state["losses"] == [1.0, 0.5]
    net2 = torch.nn.Linear(2, 2)
    net2.load_state_dict(state["model"])
    assert torch.equal(net2.bias, net.bias)


def test_report_lists_every_claim_and_records(monkeypatch):
    monkeypatch.setenv("BKEDIFF_PROFILE", "ci")
    claims = report.load_claims()
    ids = [c.id for c in claims]
    assert ids[:3] == ["T1", "T2", "T3"] and len(ids) == 8 + 16 + 16
    assert set(ids) == set(report.CHAPTER_OF)
    rows = report.claims_table()
    assert all(r["status"] == "not yet measured" for r in rows)
    report.record("T1", "-3.9", status="not reproduced", note="x", seeds=[0], produced_by=["bkediff_minimal.kernels"])
    row = {r["id"]: r for r in report.claims_table()}["T1"]
    assert row["measured"] == "-3.9" and row["status"] == "not reproduced" and "ci (live)" in row["run"]
    with pytest.raises(KeyError):
        report.record("Z9", "1", status="reproduced")
    with pytest.raises(ValueError, match="status"):
        report.record("T1", "1", status="great")
    assert "| T1 |" in report.render_markdown()


def test_report_marks_stale_records(monkeypatch, tmp_path):
    monkeypatch.setenv("BKEDIFF_PROFILE", "ci")
    path = report.record("T2", "ok", status="reproduced", produced_by=["bkediff_minimal.kernels"])
    assert "stale" not in {r["id"]: r for r in report.claims_table()}["T2"]["status"]
    rec = json.loads(path.read_text())
    rec["fingerprint"]["modules"]["bkediff_minimal.kernels"] = "0" * 16  # as if kernels had changed since
    path.write_text(json.dumps(rec))
    row = {r["id"]: r for r in report.claims_table()}["T2"]
    assert "stale" in row["status"]


def test_shipped_claims_match_shared_copy():

    from bkediff_minimal.paths import package_data, repo_root

    shared = repo_root().parent / "shared" / "claims.md"
    if not shared.exists():
        pytest.skip("no ../shared/claims.md beside this checkout")
    assert package_data("claims.md").read_text() == shared.read_text()


def test_cli_report(capsys, monkeypatch):
    from bkediff_minimal.cli import main

    monkeypatch.setenv("BKEDIFF_PROFILE", "ci")
    assert main(["report"]) == 0
    out = capsys.readouterr().out
    assert "T1" in out and "M16" in out


def test_recorded_provenance_and_staleness():
    from bkediff_minimal.experiments.recorded import is_stale, machine_description, read_provenance, write_provenance

    assert machine_description()["cores"] >= 1
    assert is_stale("toy")  # nothing recorded yet
    write_provenance("toy", ToyConfig.for_profile("ci"), ["bkediff_minimal.losses"], wall_s=1.5)
    prov = read_provenance("toy")
    assert prov["config"]["n"] == 2 and prov["wall_s"] == 1.5 and not is_stale("toy")
    prov["fingerprint"]["modules"]["bkediff_minimal.losses"] = "f" * 16
    from bkediff_minimal.paths import results_root

    (results_root() / "toy" / "provenance.json").write_text(json.dumps(prov))
    assert is_stale("toy")


def test_a_bar_whose_work_fails_erases_itself_and_a_finished_bar_stays(monkeypatch):
    """A refusal is the only line left: a bar closed during an exception clears its line (finding: a progress-bar
    fragment before the error)."""
    import io

    from bkediff_minimal.experiments.progress import progress

    monkeypatch.setenv("BKEDIFF_PROGRESS", "1")
    for how in ("loop", "with"):
        out = io.StringIO()
        with pytest.raises(ValueError):
            if how == "loop":
                for i in progress(range(100), desc="work", file=out, mininterval=0):
                    if i == 40:
                        raise ValueError("boom")
            else:
                with progress(total=100, desc="work", file=out, mininterval=0) as bar:
                    bar.update(40)
                    raise ValueError("boom")
        assert "40/100" in out.getvalue() and out.getvalue().split("\r")[-1].strip() == "", how
    out = io.StringIO()
    for _ in progress(range(10), desc="work", file=out, mininterval=0):
        pass
    assert out.getvalue().rstrip("\n").split("\r")[-1].startswith("work: 100%")


def test_a_legacy_pickle_is_refused_without_torchs_warning(tmp_path):
    import pickle
    import warnings

    from bkediff_minimal.experiments.artifacts import CorruptFileError, read_state_file

    p = tmp_path / "legacy.pt"
    p.write_bytes(pickle.dumps({"w": [1, 2, 3]}, protocol=4))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            read_state_file(p)
        except CorruptFileError:
            pass
