"""The canaries' tolerances come from measurement, and a record is judged by the machine it was made on.

`results/canary_tolerances.json` is written by ``python -m bkediff_minimal canary --measure-tolerances``: every
canary run under several instruction sets and compared with the recording machine's canary. These tests check
that the table covers every stage and follows its own rule, and that `canary.compare` decides a record from
another machine as 'verified (within tolerance)' inside the tolerance, 'differs' outside it when no module
changed, and 'stale' when one did.
"""
from __future__ import annotations

import numpy as np
import pytest

from bkediff_minimal.experiments import canary
from bkediff_minimal.experiments.machine import ISA_SETTINGS, describe, machine_description, same_arithmetic
from bkediff_minimal.paths import repo_root


@pytest.fixture
def committed_results(monkeypatch):
    monkeypatch.setenv("BKEDIFF_RESULTS", str(repo_root() / "results"))  # the committed records, not the test's


def test_the_tolerance_table_covers_every_stage_and_is_margin_times_the_measured_spread(committed_results):
    table = canary.read_tolerances()
    assert table["margin"] == canary.MARGIN
    assert {"native", "default"} <= set(table["settings"]), "measured under at least two instruction sets"
    for name in canary.RECORDED:
        rec = canary.read_record(name)
        rows = table["experiments"][name]
        assert [s["name"] for s in rec["stages"]] == list(rows), name
        for stage, row in rows.items():
            assert row["tolerance"] == pytest.approx(canary.MARGIN * row["largest"]), (name, stage)
            assert 0 < row["tolerance"] < 1e-2, (name, stage, row)  # far below a 1% change of a loss
            assert " vs " in row["between"]
        # the recording machine is one of the compared ones
        assert table["recorded_on"][name] == rec["machine"]


def test_isa_settings_name_the_three_variables():
    for name, env in ISA_SETTINGS.items():
        assert name == "native" or set(env) == {"ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS"}


def test_normwise_difference():
    a = np.array([100.0, 0.0, 1e-9])
    assert canary.normwise_difference(a, a) == 0
    assert canary.normwise_difference(a, a + [0, 1e-3, 1e-3]) == pytest.approx(1e-5)
    assert canary.normwise_difference(a, a[:2]) == float("inf")
    assert canary.normwise_difference([np.nan, 1.0], [np.nan, 1.0]) == 0
    assert canary.normwise_difference([np.nan, 1.0], [0.0, 1.0]) == float("inf")


def _case(offset: float, steps_offset: int = 0):
    exp = canary.RecordedExperiment("toy", ("bkediff_minimal.losses",), "none.py:f",
                                    {"train": ("bkediff_minimal.losses",)})
    old = {"train": {"w": np.array([1.0, -2.0, 0.5], np.float32), "steps": np.array([3, 4])}}
    new = {"train": {"w": old["train"]["w"] + np.float32(offset), "steps": old["train"]["steps"] + steps_offset}}
    other = dict(machine_description(), cpu="Some Other CPU", torch_isa="AVX512")
    rec = {"stages": [{"name": "train", "sha256": canary.stage_digest(old["train"])}], "machine": other}
    table = {"experiments": {"toy": {"train": {"tolerance": 1e-5}}}}
    return exp, rec, old, new, table


def test_a_record_from_another_machine_verifies_within_tolerance_and_differs_beyond_it():
    exp, rec, old, new, table = _case(1e-5)  # normwise 5e-6 < 1e-5
    r = canary.compare(exp, rec, old, new, [], table)
    assert r["status"] == "verified (within tolerance)" and not r["same_machine"], r
    assert "Some Other CPU" in r["detail"]
    exp, rec, old, new, table = _case(1e-3)  # 5e-4 > 1e-5, nothing changed: the machine differs
    r = canary.compare(exp, rec, old, new, [], table)
    assert r["status"] == "differs" and "arithmetic differs" in r["detail"] and "0.0005" in r["detail"], r
    r = canary.compare(exp, rec, old, new, ["bkediff_minimal.losses"], table)  # the code changed too
    assert r["status"] == "stale" and r["suspects"] == ["bkediff_minimal.losses"], r
    exp, rec, old, new, table = _case(0.0)
    assert canary.compare(exp, rec, old, new, [], table)["status"] == "verified"


def test_integer_arrays_must_agree_exactly_and_no_table_means_bits():
    exp, rec, old, new, table = _case(0.0, steps_offset=1)
    assert canary.compare(exp, rec, old, new, [], table)["status"] == "differs"
    exp, rec, old, new, _ = _case(1e-7)
    assert canary.compare(exp, rec, old, new, [], {})["status"] == "differs"  # tolerance 0 where unmeasured


def test_the_recording_machine_is_recognised():
    now = machine_description()
    assert same_arithmetic(now, now)
    assert not same_arithmetic(dict(now, cpu="x"), now)
    assert not same_arithmetic(dict(now, isa_overrides={"ATEN_CPU_CAPABILITY": "default"}), now)
    old_style = {k: now[k] for k in ("cpu", "cores", "os", "python", "torch", "torch_threads", "gpu")}
    assert same_arithmetic(old_style, now) == (not now["isa_overrides"])
    assert describe(now).startswith(now["cpu"] or "unknown")
