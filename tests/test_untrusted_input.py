"""Files a user or another machine can write are read as data, never as code; shipped files are written only when
named; a spec is range-checked where it is parsed; a reproduction check cannot pass over nothing."""
from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_no_torch_load_that_can_unpickle_code():
    bad = []
    for f in [*(REPO / "bkediff_minimal").rglob("*.py"), *(REPO / "benchmarks").rglob("*.py")]:
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if re.search(r"torch\.load\(", line) and "weights_only=True" not in line:
                bad.append(f"{f.relative_to(REPO)}:{i}: {line.strip()}")
            if "weights_only=False" in line:
                bad.append(f"{f.relative_to(REPO)}:{i}: {line.strip()}")
    assert not bad, "\n".join(bad)


class _Payload:
    """Unpickling this leaves a marker file: what a crafted checkpoint would do."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_a_crafted_checkpoint_in_a_study_folder_is_refused_not_run(tmp_path, monkeypatch):
    import torch

    from bkediff_minimal.experiments.artifacts import CorruptFileError
    from bkediff_minimal.pusht import study_results
    from bkediff_minimal.pusht.study import PushTStudyConfig
    from bkediff_minimal.pusht.study_results import compare_recorded, load_recorded

    monkeypatch.setenv("BKEDIFF_RESULTS", str(REPO / "results"))  # the committed study (read only)
    # the study's standing (its canary, 20 s) is not what this test is about
    monkeypatch.setattr(study_results, "status", lambda name, run=True: {"status": "current", "detail": ""})
    rec = load_recorded()
    name = rec["units"][0]["name"]
    marker = tmp_path / "ran"
    (tmp_path / name).mkdir()
    torch.save({"history": {"step": [1]}, "x": _Payload(marker)}, tmp_path / name / "ckpt.pt")
    with pytest.raises(CorruptFileError, match="ckpt.pt"):
        compare_recorded(PushTStudyConfig.for_profile("full"), tmp_path)
    assert not marker.exists()
    # the same with plain pickle bytes where a torch file belongs
    (tmp_path / name / "ckpt.pt").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(CorruptFileError):
        compare_recorded(PushTStudyConfig.for_profile("full"), tmp_path)
    assert not marker.exists()


@pytest.mark.parametrize("field, value", [("clip_sample", -1), ("clip_sample", float("nan")),
                                          ("pred_horizon", 10 ** 6), ("down_dims", "abc"), ("down_dims", [8] * 9),
                                          ("down_dims", [10 ** 6]), ("kernel_size", 4), ("length_scale", 0.0),
                                          ("num_train_timesteps", 10 ** 7), ("obs_horizon", True)])
def test_policy_spec_fields_are_range_checked(field, value):
    from bkediff_minimal.pusht.spec import PolicySpec

    with pytest.raises(ValueError, match=field):
        PolicySpec(**{field: value})


def test_policy_spec_accepts_every_shipped_policy_and_no_clipping():
    from bkediff_minimal.pusht.policy import DiffusionPolicy
    from bkediff_minimal.pusht.spec import PolicySpec

    assert PolicySpec(clip_sample=float("inf")).clip_sample == float("inf")
    assert PolicySpec(clip_sample=0).clip_sample == 0  # not clipped
    for f in sorted((REPO / "results" / "pusht" / "weights").glob("*.pt")):
        DiffusionPolicy.load(f)


def _cli(*args, cwd):
    env = {k: v for k, v in os.environ.items() if not k.startswith("BKEDIFF_")}
    env.update(BKEDIFF_ARTIFACTS=str(Path(cwd) / "artifacts"), BKEDIFF_PROGRESS="0")
    return subprocess.run([sys.executable, "-m", "bkediff_minimal", *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("make", ["missing", "empty"])
def test_compare_recorded_on_a_missing_or_empty_root_fails(tmp_path, make):
    root = tmp_path / "study"
    if make == "empty":
        root.mkdir()
    r = _cli("pusht-study", "--profile", "full", "--compare-recorded", "--root", str(root), cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--root" in lines[0], r.stderr


def test_the_shipped_dataset_is_not_written_without_naming_it(tmp_path):
    from bkediff_minimal.pusht.dataset import DEFAULT_PATH

    before = DEFAULT_PATH.read_bytes()
    for args in ((), ("--out", "")):
        r = _cli("pusht-dataset", "--episodes", "1", *args, cwd=tmp_path)
        assert r.returncode == 2 and "--out" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert DEFAULT_PATH.read_bytes() == before


@pytest.mark.parametrize("text", ["this is not a policy", "hello", "plain", "(((("])
def test_a_text_file_where_weights_belong_is_refused_in_one_line(tmp_path, text):
    from bkediff_minimal.experiments.artifacts import Checkpointer, CorruptFileError, read_state_file

    f = tmp_path / "ckpt.pt"
    f.write_text(text)
    with pytest.raises(CorruptFileError, match="not a readable torch weights file"):
        read_state_file(f)
    assert Checkpointer(tmp_path).load() == (0, None)  # a checkpoint like it: training starts from scratch


def test_an_error_from_a_worker_keeps_its_no_value_marker():
    from bkediff_minimal.errors import UserError

    e = pickle.loads(pickle.dumps(UserError("the sampled actions are not finite", "policy weights", expected="x")))
    assert str(e) == "the sampled actions are not finite (policy weights; expected x)" and "object at" not in str(e)


def _pickle_npz(path: Path, marker: Path) -> None:
    """An .npz whose array is an object array: loading it with pickles allowed would run _Payload."""
    import numpy as np

    arr = np.empty(1, dtype=object)
    arr[0] = _Payload(marker)
    np.savez(path, states=arr, actions=arr, episode_ends=np.array([1]))


@pytest.mark.parametrize("kind", ["policy", "training checkpoint", "dataset", "canary arrays", "study arrays",
                                  "claim record", "study unit"])
def test_a_crafted_file_of_every_kind_leaves_no_marker(tmp_path, kind):
    import json

    import torch

    marker = tmp_path / "ran"
    f = tmp_path / "crafted"
    if kind in ("policy", "training checkpoint"):
        torch.save({"spec_json": _Payload(marker), "step": 1}, f)
    elif kind in ("dataset", "canary arrays", "study arrays"):
        f = f.with_suffix(".npz")
        _pickle_npz(f, marker)
    elif kind == "claim record":
        f.write_text(json.dumps({"id": "T1", "status": "reproduced", "__reduce__": str(marker)}))
    else:
        (tmp_path / "unit").mkdir()
        (tmp_path / "unit" / "train.json").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(Exception) as info:  # noqa: PT011 - each kind refuses in its own words; none may run it
        if kind == "policy":
            from bkediff_minimal.pusht.policy import DiffusionPolicy

            DiffusionPolicy.load(f)
        elif kind == "training checkpoint":
            from bkediff_minimal.experiments.artifacts import read_state_file

            read_state_file(f)
        elif kind == "dataset":
            from bkediff_minimal.pusht import dataset

            dataset.load(f)
        elif kind in ("canary arrays", "study arrays"):
            from bkediff_minimal.experiments.artifacts import read_arrays

            read_arrays(f)
        elif kind == "claim record":
            from bkediff_minimal.claims.records import read_records

            recs = read_records(tmp_path)  # JSON is plain data: read, never evaluated
            assert recs["T1"]["__reduce__"] == str(marker)
            raise ValueError("read as data")
        else:
            from bkediff_minimal.pusht.study import load_unit

            load_unit(tmp_path / "unit")
    assert not isinstance(info.value, (AssertionError, NameError)), info.value
    assert not marker.exists(), f"{kind}: the crafted file ran code"
