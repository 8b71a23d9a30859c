"""Results you can trust after any edit: computed dependencies, meaning hashes, canaries, safe concurrent writes.

The edits are made to a copy of the checkout in a temporary folder (package, results, benchmarks), and the code
that must notice them runs there in a fresh process, exactly as after a real edit.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from checkout_copies import copy_checkout as _copy_checkout, edit as _edit, run_in as _run_in  # noqa: E402

from bkediff_minimal.experiments import artifacts
from bkediff_minimal.experiments.provenance import SourceTree, normalized_source, source_meaning_hash
from bkediff_minimal.paths import repo_root

REPO = repo_root()


# ------------------------------------------------------------------------------------------ hashing
def test_meaning_hash_ignores_docs_and_layout_but_not_code():
    a = 'def f(x, y=1):\n    """Doc."""\n    # why\n    return x + y\n'
    b = '"""Module doc."""\n\n\ndef f(x, y=1):   # a comment\n    return (x +\n            y)\n'
    assert source_meaning_hash(a) == source_meaning_hash(b)
    for changed in ('def f(x, y=2):\n    return x + y\n', 'def f(x, y=1):\n    return x - y\n',
                    'def f(x, z=1):\n    return x + z\n', 'def f(x, y=1):\n    return y + x\n'):
        assert source_meaning_hash(changed) != source_meaning_hash(a), changed
    assert "lineno" not in normalized_source(a)


def test_closure_follows_function_local_and_relative_imports(tmp_path):
    tree = SourceTree(_copy_checkout(tmp_path))
    toy = tree.closure(["bkediff_minimal.toy"])
    assert "bkediff_minimal.kernels" in toy  # the dependency the hand-kept list missed
    study = tree.closure(["bkediff_minimal.pusht.study"])
    for m in ("bkediff_minimal.spectra", "bkediff_minimal.pusht.dataset", "bkediff_minimal.pusht.geometry",
              "bkediff_minimal.residual", "bkediff_minimal.losses"):
        assert m in study, m
    fp = tree.fingerprint(["bkediff_minimal.pusht.train"])
    assert any(d.endswith("pusht_expert_demos.npz") for d in fp["data"])  # named by dataset.py
    assert "bkediff_minimal.conwip.configs" in tree.closure(["bkediff_minimal.conwip.forecasters"])


def test_module_names_from_a_record_cannot_leave_the_package(tmp_path):
    tree = SourceTree(_copy_checkout(tmp_path))
    for bad in ("os", "bkediff_minimal.x/../../etc", "bkediff_minimal..kernels", "../bkediff_minimal"):
        assert tree.module_file(bad) is None


def test_docstring_edit_keeps_every_key_and_a_token_changes_it(tmp_path):
    tree_dir = _copy_checkout(tmp_path)
    roots = [["bkediff_minimal.toy"], ["bkediff_minimal.pusht.study"], ["bkediff_minimal.conwip.forecast_eval"],
             ["bkediff_minimal.hj.line_filter"]]
    before = [SourceTree(tree_dir).fingerprint(r)["hash"] for r in roots]
    k = tree_dir / "bkediff_minimal" / "kernels.py"
    _edit(k, '"""', '"""A new first line of the docstring.\n\n')
    k.write_text(k.read_text() + "\n# a trailing comment\n")
    assert [SourceTree(tree_dir).fingerprint(r)["hash"] for r in roots] == before
    _edit(k, "math.sqrt(3.0) * r", "math.sqrt(3.0000001) * r")  # one token of the Matérn 3/2 formula
    after = [SourceTree(tree_dir).fingerprint(r)["hash"] for r in roots]
    assert after[0] != before[0] and after[1] != before[1]
    assert after[3] == before[3]  # the HJ filter does not depend on kernels


def test_one_tree_keeps_its_hashes_until_a_file_changes(tmp_path):
    """A `SourceTree` keeps what it parsed per file (the chapters fingerprint the same modules many times), keyed
    on the file's modification time and size: an edit, a new import or a new data file name are seen at once."""
    tree_dir = _copy_checkout(tmp_path)
    tree = SourceTree(tree_dir)
    roots = ["bkediff_minimal.toy"]
    before = tree.fingerprint(roots)
    assert tree.fingerprint(roots) == before == SourceTree(tree_dir).fingerprint(roots)
    k = tree_dir / "bkediff_minimal" / "kernels.py"
    _edit(k, "math.sqrt(3.0) * r", "math.sqrt(3.0000001) * r")
    edited = tree.fingerprint(roots)
    assert edited["modules"]["bkediff_minimal.kernels"] != before["modules"]["bkediff_minimal.kernels"]
    assert edited == SourceTree(tree_dir).fingerprint(roots)
    k.write_text(k.read_text() + "\nfrom .hj import solver  # noqa\nDATA = 'pusht_expert_demos.npz'\n")
    grown = tree.fingerprint(roots)
    assert "bkediff_minimal.hj.solver" in grown["modules"]
    assert any(d.endswith("pusht_expert_demos.npz") for d in grown["data"])
    assert grown == SourceTree(tree_dir).fingerprint(roots)


def test_changed_dataset_byte_changes_the_pusht_keys(tmp_path):
    tree_dir = _copy_checkout(tmp_path)
    roots = ["bkediff_minimal.pusht.train"]
    before = SourceTree(tree_dir).fingerprint(roots)["hash"]
    npz = tree_dir / "bkediff_minimal" / "pusht" / "data" / "pusht_expert_demos.npz"
    raw = bytearray(npz.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    npz.write_bytes(bytes(raw))
    assert SourceTree(tree_dir).fingerprint(roots)["hash"] != before


def test_kernel_change_recomputes_the_toy(tmp_path):
    tree_dir = _copy_checkout(tmp_path)
    code = """
        from bkediff_minimal.toy import ToyDiffusionConfig, run_toy
        r = run_toy(ToyDiffusionConfig.for_profile("ci"))
        print(r["_meta"]["key"], float(sum(v.sum() for k, v in r.items() if k.startswith("samples/"))))
    """
    key1, s1 = _run_in(tree_dir, code).split()
    assert _run_in(tree_dir, code).split() == [key1, s1]  # a cache hit
    _edit(tree_dir / "bkediff_minimal" / "kernels.py", "math.sqrt(3.0) * r", "math.sqrt(2.0) * r")
    key2, s2 = _run_in(tree_dir, code).split()
    assert key2 != key1 and s2 != s1


def test_lambda_of_a_chapter_is_keyed_on_what_it_calls():
    from bkediff_minimal import kernels, losses
    from bkediff_minimal.experiments.provenance import roots_of

    f = lambda work: kernels.matern_gram  # noqa: E731
    g = lambda work: losses.mse_loss  # noqa: E731
    assert roots_of(f)[0] == ["bkediff_minimal.kernels"] and roots_of(g)[0] == ["bkediff_minimal.losses"]
    assert artifacts.source_hash(f) != artifacts.source_hash(g)


# ------------------------------------------------------------------------------------------ safe writes
def _race_worker(root: str, q) -> None:
    os.environ["BKEDIFF_ARTIFACTS"] = root
    import time

    from bkediff_minimal.experiments.artifacts import cached

    def compute(work):
        time.sleep(0.3)
        (work / "ckpt.pt").write_bytes(os.urandom(1000))
        return {"x": 1.0, "arr": np.arange(100_000, dtype=float)}

    try:
        r = cached("race", {"k": 1}, compute)
        q.put(float(r["arr"].sum()))
    except Exception as e:  # reported to the parent
        q.put(repr(e))


@pytest.mark.parametrize("trial", range(3))
def test_processes_racing_on_one_key_leave_one_readable_entry(tmp_path, trial):
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_race_worker, args=(str(tmp_path), q)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    got = [q.get(timeout=5) for _ in procs]
    assert got == [float(np.arange(100_000).sum())] * 3, got
    entries = list((tmp_path / "race").iterdir())
    keys = [e for e in entries if e.is_dir()]
    assert len(keys) == 1 and not list(keys[0].glob("*.tmp*"))
    with np.load(keys[0] / "arrays.npz") as z:
        assert z["arr"].shape == (100_000,)


def test_truncated_cache_entry_is_named_and_recomputed(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("BKEDIFF_ARTIFACTS", str(tmp_path))
    calls = []

    def compute(work):
        calls.append(1)
        return {"arr": np.arange(10.0), "x": 2}

    r = artifacts.cached("trunc", {"a": 1}, compute)
    npz = Path(r["_dir"]).parent / "arrays.npz"
    npz.write_bytes(npz.read_bytes()[:20])
    r2 = artifacts.cached("trunc", {"a": 1}, compute)
    assert len(calls) == 2 and list(r2["arr"]) == list(np.arange(10.0))
    err = capsys.readouterr().err
    assert "unreadable" in err and "arrays.npz" in err and len(err.strip().splitlines()) == 1
    js = Path(r["_dir"]).parent / "result.json"
    js.write_text(js.read_text() + "}garbage")
    artifacts.cached("trunc", {"a": 1}, compute)
    assert len(calls) == 3 and "result.json" in capsys.readouterr().err


def test_truncated_checkpoint_falls_back_to_the_previous_one(tmp_path, capsys):
    import torch

    ck = artifacts.Checkpointer(tmp_path)
    net = torch.nn.Linear(3, 3)
    ck.save(10, model=net)
    ck.save(20, model=net)
    ck.path.write_bytes(ck.path.read_bytes()[:50])
    step, state = ck.load()
    assert step == 10 and "model" in state
    assert "resuming from" in capsys.readouterr().err
    ck.prev.write_bytes(b"not a checkpoint")
    assert ck.load() == (0, None)
    assert "from scratch" in capsys.readouterr().err


def test_truncated_weights_give_a_one_line_error(tmp_path):
    import torch

    p = artifacts.save_state_dict(torch.nn.Linear(2, 2), tmp_path / "w.pt")
    p.write_bytes(p.read_bytes()[:30])
    with pytest.raises(artifacts.CorruptFileError, match="not a readable torch weights file") as e:
        artifacts.load_state_dict(torch.nn.Linear(2, 2), p)
    assert "\n" not in str(e.value)


def test_train_cached_racing_processes(tmp_path):
    """Two processes training one PushT policy key: both finish with the same policy, no crash."""
    code = """
        import sys, torch
        torch.set_num_threads(1)
        from bkediff_minimal.pusht.train import PolicyTrainConfig, train_cached
        r = train_cached(PolicyTrainConfig.for_profile("ci", arm="colored-cm"), show_progress=False)
        print(r["_meta"]["key"])
    """
    env = dict(os.environ, BKEDIFF_ARTIFACTS=str(tmp_path), BKEDIFF_PROGRESS="0")
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-800:] for o in outs]
    assert outs[0][0] == outs[1][0]
