"""The book's execution cache (`web.execution`): keys, the skip rule, and a real Jupyter Book build reading it."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from nbformat.v4 import new_output

from bkediff_minimal.experiments.provenance import current_tree
from bkediff_minimal.web import execution as ex

CODE = 'import secrets\nimport bkediff_minimal.kernels\nprint("token", secrets.token_hex(8))'


def _myst(title: str = "A page", code: str = CODE) -> str:
    """A MyST Markdown notebook of one heading and one code cell, written by jupytext as the chapters are."""
    import jupytext
    from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

    nb = new_notebook(cells=[new_markdown_cell(f"# {title}"), new_code_cell(code)],
                      metadata={"kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"}})
    return jupytext.writes(nb, fmt="md:myst")


CHAPTER = _myst()


def _chapter(tmp_path: Path, text: str = CHAPTER) -> Path:
    p = tmp_path / "page.md"
    p.write_text(text)
    return p


def test_library_part_of_the_key_is_the_provenance_fingerprint_of_the_imported_closure(tmp_path):
    nb = ex.read_as_mystnb(_chapter(tmp_path))
    roots = ex._imported_modules(nb)
    assert "bkediff_minimal.kernels" in roots
    assert ex._library_hash(roots) == current_tree().fingerprint(roots)["hash"]
    assert ex._library_hash(["bkediff_minimal.kernels"]) != ex._library_hash(["bkediff_minimal.conwip.line"])


def test_key_changes_with_the_chapter_the_profile_and_the_imports(tmp_path):
    p = _chapter(tmp_path)
    k = ex.execution_key(str(p), "book")
    assert ex.execution_key(str(p), "book") == k
    assert ex.execution_key(str(p), "ci")["key"] != k["key"]
    p.write_text(_myst(title="A page, retitled"))  # prose counts: the page shows it
    assert ex.execution_key(str(p), "book")["chapter"] != k["chapter"]
    p.write_text(_myst(code=CODE.replace("bkediff_minimal.kernels", "bkediff_minimal.ou")))
    k2 = ex.execution_key(str(p), "book")
    assert k2["library"] != k["library"] and k2["key"] != k["key"]


def test_the_claim_records_enter_only_the_report_chapters_key(tmp_path, monkeypatch):
    results = tmp_path / "results"
    (results / "claims" / "book").mkdir(parents=True)
    (results / "pusht").mkdir()
    (results / "pusht" / "runs.json").write_text("{}")
    monkeypatch.setenv("BKEDIFF_RESULTS", str(results))
    before = (ex._results_hash(False), ex._results_hash(True))
    (results / "claims" / "book" / "T1.json").write_text("{}")
    assert ex._results_hash(False) == before[0] and ex._results_hash(True) != before[1]
    (results / "pusht" / "runs.json").write_text('{"changed": 1}')
    assert ex._results_hash(False) != before[0]


def test_stored_run_matches_what_mystnb_looks_up_and_carries_its_key(tmp_path):
    from jupyter_cache import get_cache

    p = _chapter(tmp_path)
    nb = ex.read_as_mystnb(p)
    cache = get_cache(str(tmp_path / "cache"))
    assert ex.cached_key(cache, nb) is None
    executed = ex.read_as_mystnb(p)
    code = next(c for c in executed.cells if c.cell_type == "code")
    code.outputs = [new_output("stream", name="stdout", text="token cached\n")]
    code.metadata["execution"] = {"iopub.status.idle": "2026-01-01T00:00:00Z"}  # as nbclient adds
    ex._store(cache, p, executed, "k1", 1.0)
    assert ex.cached_key(cache, ex.read_as_mystnb(p)) == "k1"
    ex._store(cache, p, executed, "k2", 1.0)  # a new key replaces the old run
    assert ex.cached_key(cache, ex.read_as_mystnb(p)) == "k2"
    assert len(cache.list_cache_records()) == 1


def test_order_puts_long_chapters_first_and_the_report_last():
    order = ex._order(["a", ex.LAST, "b", "c"], {"a": 10.0, "b": 300.0})
    assert order[0] == "c" and order[1] == "b" and order[-1] == ex.LAST  # unknown counts as long


def test_a_chapter_that_takes_every_slot_starts_first_even_when_it_looks_short():
    (wide,) = ex.SLOTS  # chapter 11: its two live trainings side by side
    order = ex._order(["a", ex.LAST, wide, "b"], {"a": 900.0, "b": 300.0, wide: 56.0})  # 56 s: a cached claims run
    assert order == [wide, "a", "b", ex.LAST]


def test_a_chapter_that_reads_another_runs_again_with_it():
    every = {"11_pusht_training", "12_pusht_residual", "21_wip_forecasting", "22_bottleneck_detection",
             "23_hj_dispatch", "01_gaussian_measures", ex.LAST}
    assert ex.with_readers(set(), every) == set()
    assert ex.with_readers({"01_gaussian_measures"}, every) == {"01_gaussian_measures", ex.LAST}
    assert ex.with_readers({"22_bottleneck_detection"}, every) == {"22_bottleneck_detection", "23_hj_dispatch",
                                                                     ex.LAST}
    assert ex.with_readers({"11_pusht_training"}, every - {ex.LAST}) == {"11_pusht_training", "12_pusht_residual"}


def test_expected_times_come_from_the_chapter_times_else_the_claims_run(tmp_path, monkeypatch):
    import json

    (tmp_path / "claims" / "book").mkdir(parents=True)
    (tmp_path / "claims" / "book" / "provenance.json").write_text(json.dumps(
        {"chapters": {"11_pusht_training": {"wall_s": 700.0}, "01_gaussian_measures": {"wall_s": 9.0}}}))
    (tmp_path / "chapter_times.json").write_text(json.dumps(
        {"chapters": {"01_gaussian_measures": {"book": {"seconds": 12.0}}}}))
    monkeypatch.setenv("BKEDIFF_RESULTS", str(tmp_path))
    assert ex._expected_seconds("book") == {"11_pusht_training": 700.0, "01_gaussian_measures": 12.0}


def test_execute_runs_a_chapter_once_then_finds_it_current(tmp_path):
    first = ex.execute_book("ci", jobs=2, cache_dir=tmp_path / "c", chapters=["00_intro"], log=lambda m: None)
    entry = first["chapters"]["00_intro"]
    assert first["ok"] and entry["cached"] is False and entry["seconds"] > 0
    again = ex.execute_book("ci", jobs=2, cache_dir=tmp_path / "c", chapters=["00_intro"], log=lambda m: None)
    assert again["ok"] and again["chapters"]["00_intro"] == {"cached": True}
    assert [r["current"] for r in ex.plan("ci", tmp_path / "c", ["00_intro"])] == [True]
    assert "cached" in ex.times_table(again)


def _fake_run(stem, profile, env, timeout):
    """Stands in for a chapter's kernel in the scheduling test: logs when it ran, returns the unexecuted page."""
    import time

    import nbformat

    from bkediff_minimal.experiments.chapter import chapter_path

    log = Path(os.environ["FAKE_RUN_LOG"])
    t0 = time.time()
    time.sleep(0.3)
    with open(log, "a") as f:
        f.write(f"{stem} {t0} {time.time()}\n")
    return {"chapter": stem, "seconds": 0.3, "notebook": nbformat.writes(ex.read_as_mystnb(chapter_path(stem)))}


def test_schedule_gives_chapter_11_both_slots_and_runs_its_reader_after_it(tmp_path, monkeypatch):
    monkeypatch.setattr(ex, "_run_one", _fake_run)
    monkeypatch.setenv("FAKE_RUN_LOG", str(tmp_path / "log"))
    chapters = ["00_intro", "01_gaussian_measures", "12_pusht_residual", "11_pusht_training", "02_mercer_spectra"]
    res = ex.execute_book("ci", jobs=2, cache_dir=tmp_path / "c", chapters=chapters, log=lambda m: None)
    assert res["ok"] and all(not e["cached"] for e in res["chapters"].values())
    spans = {ln.split()[0]: tuple(map(float, ln.split()[1:])) for ln in (tmp_path / "log").read_text().splitlines()}
    assert set(spans) == set(chapters)
    a11, b11 = spans["11_pusht_training"]
    for stem, (a, b) in spans.items():
        if stem != "11_pusht_training":
            assert b <= a11 or a >= b11, f"{stem} ran beside chapter 11"
    assert spans["12_pusht_residual"][0] >= b11
    overlap = [(s, t) for s in spans for t in spans
               if s < t and spans[s][0] < spans[t][1] and spans[t][0] < spans[s][1]]
    assert overlap, "two one-slot chapters should have run side by side"
    again = ex.execute_book("ci", jobs=2, cache_dir=tmp_path / "c", chapters=chapters, log=lambda m: None)
    assert all(e == {"cached": True} for e in again["chapters"].values())


def _fake_run_releasing(stem, profile, env, timeout):
    """Chapter 11 gives a slot back 0.3 s in (as its live study does when training ends), then runs 1.2 s more."""
    if stem != "11_pusht_training":
        return _fake_run(stem, profile, env, timeout)
    import time

    import nbformat

    from bkediff_minimal.experiments.chapter import CORES_ENV, chapter_path, cores_in_use

    t0 = time.time()
    time.sleep(0.3)
    os.environ[CORES_ENV] = env[CORES_ENV]  # as the chapter's kernel inherits it
    cores_in_use(1)
    time.sleep(1.2)
    with open(os.environ["FAKE_RUN_LOG"], "a") as f:
        f.write(f"{stem} {t0} {time.time()} {t0 + 0.3}\n")
    return {"chapter": stem, "seconds": 1.5, "notebook": nbformat.writes(ex.read_as_mystnb(chapter_path(stem)))}


def test_a_chapter_that_gives_a_slot_back_has_the_next_chapter_start_beside_it(tmp_path, monkeypatch):
    monkeypatch.setattr(ex, "_run_one", _fake_run_releasing)
    monkeypatch.setenv("FAKE_RUN_LOG", str(tmp_path / "log"))
    chapters = ["00_intro", "01_gaussian_measures", "12_pusht_residual", "11_pusht_training"]
    res = ex.execute_book("ci", jobs=2, cache_dir=tmp_path / "c", chapters=chapters, log=lambda m: None)
    assert res["ok"]
    spans = {ln.split()[0]: tuple(map(float, ln.split()[1:])) for ln in (tmp_path / "log").read_text().splitlines()}
    a11, b11, released = spans["11_pusht_training"]
    beside = [s for s in ("00_intro", "01_gaussian_measures") if released <= spans[s][0] < b11]
    assert beside, "no chapter started beside chapter 11 after it gave a slot back"
    for s in ("00_intro", "01_gaussian_measures"):
        assert spans[s][0] >= released, f"{s} started while chapter 11 held both slots"
    assert spans["12_pusht_residual"][0] >= b11  # the reader still waits for the whole chapter


def test_cores_in_use_writes_the_schedulers_file_and_nothing_without_one(tmp_path, monkeypatch):
    from bkediff_minimal.experiments.chapter import CORES_ENV, cores_in_use

    monkeypatch.delenv(CORES_ENV, raising=False)
    cores_in_use(1)  # a chapter run by hand: nothing to tell
    assert not list(tmp_path.iterdir())
    monkeypatch.setenv(CORES_ENV, str(tmp_path / "ch.cores"))
    cores_in_use(0)
    assert (tmp_path / "ch.cores").read_text() == "1" and len(list(tmp_path.iterdir())) == 1


def _fake_fail(stem, profile, env, timeout):
    if stem == "01_gaussian_measures":
        return {"chapter": stem, "seconds": 0.1, "error": "CellExecutionError: ValueError: broken on purpose"}
    return _fake_run(stem, profile, env, timeout)


def test_a_failing_chapter_is_named_and_the_others_are_kept(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(ex, "_run_one", _fake_fail)
    monkeypatch.setenv("FAKE_RUN_LOG", str(tmp_path / "log"))
    args = ["execute", "--profile", "ci", "--cache", str(tmp_path / "c"), "--chapters", "00_intro",
            "01_gaussian_measures"]
    from bkediff_minimal.cli import main

    assert main(args) == 1
    out, err = capsys.readouterr()
    assert "01_gaussian_measures: FAILED" in out and "broken on purpose" in out
    assert err.strip() == "error: 1 chapter(s) failed: 01_gaussian_measures"
    current = {r["chapter"]: r["current"] for r in ex.plan("ci", tmp_path / "c", ["00_intro", "01_gaussian_measures"])}
    assert current == {"00_intro": True, "01_gaussian_measures": False}


def test_bad_arguments_fail_before_any_work(tmp_path):
    from bkediff_minimal.errors import UserError

    with pytest.raises(UserError, match="--jobs"):
        ex.execute_book("book", jobs=0, cache_dir=tmp_path / "c")
    with pytest.raises(UserError, match="--chapters"):
        ex.execute_book("book", chapters=["no_such_chapter"], cache_dir=tmp_path / "c")
    with pytest.raises(UserError, match="--profile"):
        ex.execute_book("nope", cache_dir=tmp_path / "c")
    assert not (tmp_path / "c").exists()
    out = subprocess.run([sys.executable, "-m", "bkediff_minimal", "execute", "--jobs", "0", "--cache",
                          str(tmp_path / "c")], capture_output=True, text=True)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "--jobs" in out.stderr


def test_a_cached_chapter_renders_from_the_cache_without_running(tmp_path):
    """A one-page Jupyter Book built with BKEDIFF_BOOK_CACHE: the page shows the cached output, not a new run."""
    jb = Path(sys.executable).with_name("jupyter-book")
    if not jb.exists():
        pytest.skip("jupyter-book is not installed next to this Python")
    book = tmp_path / "book"
    book.mkdir()
    p = _chapter(book)
    (book / "_toc.yml").write_text("format: jb-book\nroot: page\n")
    (book / "_config.yml").write_text(textwrap.dedent("""\
        title: t
        execute:
          execute_notebooks: force
        parse:
          myst_enable_extensions: [amsmath, dollarmath, colon_fence, deflist, substitution]
        sphinx:
          extra_extensions: [bkediff_minimal.web.sphinx_book]
          config:
            mathjax_path: mathjax/tex-chtml.js
        """))
    from jupyter_cache import get_cache

    cache_dir = tmp_path / "cache"
    executed = ex.read_as_mystnb(p)
    next(c for c in executed.cells if c.cell_type == "code").outputs = [
        new_output("stream", name="stdout", text="token from-the-cache\n")]
    ex._store(get_cache(str(cache_dir)), p, executed, "k", 1.0)
    env = dict(os.environ, **{ex.CACHE_ENV: str(cache_dir)})
    out = subprocess.run([str(jb), "build", str(book)], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    html = (book / "_build" / "html" / "page.html").read_text()
    assert "token from-the-cache" in html
    # without the variable _config.yml's force executes the page: a fresh token, not the cached one
    out = subprocess.run([str(jb), "build", str(book), "--all"], capture_output=True, text=True,
                         env={k: v for k, v in env.items() if k != ex.CACHE_ENV}, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    html = (book / "_build" / "html" / "page.html").read_text()
    assert "token from-the-cache" not in html and "token " in html
