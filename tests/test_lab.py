"""`make lab`: JupyterLab serves the chapters as notebooks, runs them in a kernel, and saves them back as MyST.

The server is started as `make lab` starts it (``jupyter lab --config=lab/jupyter_lab_config.py``), headless, on a
free port with a random token, and shut down through its API.
"""
from __future__ import annotations

import asyncio
import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import nbformat
import pytest

from bkediff_minimal.experiments.chapter import book_chapters, chapter_setup, execute_chapter

ROOT = Path(__file__).resolve().parents[1]
CHAPTER = "02_mercer_spectra"  # what the contents API is asked for
RUN_CHAPTER = "04_substitutions"  # executed in ci: seconds, and it caches what it trains (`cached`)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str, token: str | None) -> tuple[int, dict]:
    req = urllib.request.Request(url, headers={"Authorization": f"token {token}"} if token else {})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read() or b"{}")
    except urllib.error.HTTPError as err:
        return err.code, {}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A JupyterLab server on the checkout, configured as `make lab` does; yields (base url, token, process)."""
    home = tmp_path_factory.mktemp("lab_home")
    port, token = _free_port(), secrets.token_hex(16)
    env = dict(os.environ, JUPYTER_RUNTIME_DIR=str(home / "runtime"), JUPYTER_CONFIG_DIR=str(home / "config"),
               JUPYTERLAB_SETTINGS_DIR=str(home / "settings"), JUPYTERLAB_WORKSPACES_DIR=str(home / "workspaces"))
    cmd = [sys.executable, "-m", "jupyterlab", f"--config={ROOT / 'lab' / 'jupyter_lab_config.py'}",
           "--no-browser", "--allow-root", "--ServerApp.ip=127.0.0.1", f"--ServerApp.port={port}",
           "--ServerApp.port_retries=0", f"--IdentityProvider.token={token}"]
    log = open(home / "server.log", "w")
    proc = subprocess.Popen(cmd, cwd=home, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        if proc.poll() is not None:
            raise AssertionError("jupyter lab exited at start:\n" + (home / "server.log").read_text()[-3000:])
        try:
            if _get(f"{base}/api/status", token)[0] == 200:
                break
        except OSError:
            pass
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("jupyter lab did not answer within 60 s")
        time.sleep(0.3)
    yield base, token, proc
    if proc.poll() is None:  # a failed test before the shutdown test: do not leave the server running
        proc.kill()
        proc.wait(10)
    log.close()


def test_contents_api_serves_a_chapter_as_a_notebook(lab):
    base, token, _ = lab
    status, model = _get(f"{base}/api/contents/book/{CHAPTER}.md?type=notebook&content=1", token)
    assert status == 200
    assert model["type"] == "notebook" and model["format"] == "json" and model["path"] == f"book/{CHAPTER}.md"
    nb = nbformat.from_dict(model["content"])
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert len(code) > 5 and any(c.cell_type == "markdown" for c in nb.cells)
    assert f'chapter_setup("{CHAPTER}"' in code[0].source  # the header cell comes first
    assert nb.metadata["jupytext"]["text_representation"]["format_name"] == "myst"
    assert nb.metadata["kernelspec"]["name"] == "python3"
    # without the token the server refuses
    assert _get(f"{base}/api/contents/book/{CHAPTER}.md?type=notebook&content=1", None)[0] in (401, 403)
    # a double click on a chapter opens it as a notebook (lab/overrides.json), and the browser starts in book/
    status, settings = _get(f"{base}/lab/api/settings/@jupyterlab/docmanager-extension:plugin", token)
    assert status == 200
    viewers = settings["schema"]["properties"]["defaultViewers"]["default"]
    assert viewers["markdown"] == viewers["myst"] == "Jupytext Notebook"


def _result_files(cache: Path) -> dict[str, int]:
    return {str(p.relative_to(cache)): p.stat().st_mtime_ns for p in cache.rglob("result.json")}


def test_chapter_runs_in_a_kernel_and_a_restart_picks_up_the_cache(lab, tmp_path, monkeypatch):
    """The notebook the server hands out runs in a python3 kernel (ci); a fresh kernel reuses the cache."""
    monkeypatch.delenv("BKEDIFF_RESULTS")  # the kernel sees the checkout's results/, as in JupyterLab
    base, token, _ = lab
    status, model = _get(f"{base}/api/contents/book/{RUN_CHAPTER}.md?type=notebook&content=1", token)
    assert status == 200
    cache = tmp_path / "_artifacts"
    first = execute_chapter(RUN_CHAPTER, "ci", artifacts=cache, notebook=nbformat.from_dict(model["content"]))
    outputs = first["notebook"].cells[next(i for i, c in enumerate(first["notebook"].cells)
                                           if c.cell_type == "code")].outputs
    # one output: an HTML line with the rest folded under it (<details>), and all of it as plain text
    assert [o.output_type for o in outputs] == ["display_data"]
    assert "<details" in outputs[0].data["text/html"] and '0.9em">Profile ci · fixed seeds · ' in \
        outputs[0].data["text/html"]
    header = outputs[0].data["text/plain"]
    assert f"Chapter {RUN_CHAPTER} runs in profile 'ci' (from BKEDIFF_PROFILE)" in header
    assert "book " in header and "ci " in header
    written = _result_files(cache)
    assert written, "the chapter cached nothing"
    # a kernel restart: a new kernel on the same notebook and cache computes nothing again
    _, model = _get(f"{base}/api/contents/book/{RUN_CHAPTER}.md?type=notebook&content=1", token)
    again = execute_chapter(RUN_CHAPTER, "ci", artifacts=cache, notebook=nbformat.from_dict(model["content"]))
    assert _result_files(cache) == written
    assert again["seconds"] > 0


def test_lab_shuts_down_cleanly(lab):
    base, token, proc = lab
    req = urllib.request.Request(f"{base}/api/shutdown", method="POST", headers={"Authorization": f"token {token}"})
    with urllib.request.urlopen(req, timeout=30) as r:
        assert r.status in (200, 204)
    assert proc.wait(timeout=30) == 0


@pytest.mark.parametrize("chapter", book_chapters())
def test_saving_from_the_lab_writes_the_same_chapter_back(chapter, tmp_path):
    """JupyterLab's contents manager (jupytext's) reads a chapter and saves it back: the same MyST file, same
    front matter, same cells, no .ipynb beside it."""
    from jupyter_server.services.contents.largefilemanager import AsyncLargeFileManager
    from jupytext.async_contentsmanager import build_async_jupytext_contents_manager_class

    (tmp_path / "book").mkdir()
    src = ROOT / "book" / f"{chapter}.md"
    shutil.copy(src, tmp_path / "book" / src.name)
    shutil.copy(ROOT / "jupytext.toml", tmp_path / "jupytext.toml")
    cm = build_async_jupytext_contents_manager_class(AsyncLargeFileManager)(root_dir=str(tmp_path))
    path = f"book/{src.name}"

    async def round_trip():
        model = await cm.get(path, type="notebook", content=True)
        await cm.save(model, path)
        return model, await cm.get(path, type="notebook", content=True)

    before, after = asyncio.run(round_trip())
    assert sorted(p.name for p in (tmp_path / "book").iterdir()) == [src.name]
    original, saved = src.read_text(), (tmp_path / path).read_text()
    front = lambda text: text.split("\n---\n", 1)[0]  # noqa: E731
    assert front(saved) == front(original)
    assert [(c.cell_type, c.source, c.metadata) for c in after["content"].cells] == \
        [(c.cell_type, c.source, c.metadata) for c in before["content"].cells]


def test_chapter_setup_sets_the_profile_for_the_kernel(monkeypatch, capsys):
    import bkediff_minimal.experiments.chapter as chapter
    from bkediff_minimal.experiments import current_profile

    monkeypatch.setattr(chapter, "_STARTED_WITH", None)
    monkeypatch.delenv("BKEDIFF_PROFILE", raising=False)
    assert chapter_setup(CHAPTER, profile="ci") == "ci" == current_profile()
    assert "profile 'ci' (set in this cell)" in capsys.readouterr().out
    assert chapter_setup(CHAPTER) == "book" == current_profile()  # profile=None: back to how the kernel started
    out = capsys.readouterr().out
    assert "BKEDIFF_PROFILE is not set" in out and 'profile="ci"' in out
    with pytest.raises(ValueError):
        chapter_setup(CHAPTER, profile="huge")


def test_header_prints_recorded_times_and_says_when_there_are_none(tmp_path):
    from bkediff_minimal.experiments.chapter import chapter_header, format_duration, load_times, record_time

    path = tmp_path / "chapter_times.json"
    machine = {"cpu": "Test CPU", "cores": 2}
    record_time(CHAPTER, "ci", {"seconds": 12.4, "cached_seconds": 3.0, "date": "2026-01-02T03:04:05",
                                "commit": "abc1234", "machine": machine}, path=path)
    with pytest.raises(ValueError):
        record_time(CHAPTER, "ci", {"seconds": None}, path=path)
    text = chapter_header(CHAPTER, "ci", "from BKEDIFF_PROFILE", times=load_times(path))
    assert " *ci    12 s; again, from its cache, 3 s" in text and "2026-01-02, commit abc1234" in text
    assert "  book  not measured yet" in text and "Test CPU" in text
    assert "This machine is another" in text  # a recorded time is the recording machine's, and says so
    assert "not measured yet" in chapter_header("99_new", "book", "x", times=load_times(path)).split("book")[-1]
    assert [format_duration(s) for s in (0.4, 59.6, 61, 3725)] == ["0 s", "1 min 00 s", "1 min 01 s", "1 h 02 min"]
    from bkediff_minimal.experiments.chapter import times_table

    table = times_table(load_times(path), chapters=[CHAPTER, "99_new"])
    assert f"| {CHAPTER} | 12 s | 3 s | not measured yet |  |" in table and "| 99_new | not measured yet |" in table


def test_recorded_chapter_times_are_measurements():
    """results/chapter_times.json: each entry names its date, commit and machine; times are positive."""
    from bkediff_minimal.experiments.chapter import load_times

    data = load_times(ROOT / "results" / "chapter_times.json")
    for chapter, profiles in data["chapters"].items():
        for profile, e in profiles.items():
            assert profile in ("ci", "book"), (chapter, profile)
            assert e["seconds"] > 0 and (e["cached_seconds"] is None or e["cached_seconds"] > 0), (chapter, profile)
            assert e["date"][:2] == "20" and e["commit"] and e["machine"]["cpu"] and e["machine"]["cores"]


@pytest.mark.parametrize("chapter", book_chapters())
def test_first_code_cell_is_the_short_profile_header(chapter):
    from bkediff_minimal.experiments.chapter import read_chapter

    nb = read_chapter(chapter)
    first = next((c for c in nb.cells if c.cell_type == "code"), None)
    if first is None:
        pytest.skip("a page without code (notation, glossary, ...)")
    assert f'chapter_setup("{chapter}", profile=None)' in first.source
    assert len(first.source.splitlines()) < 15
    assert not set(first.metadata.get("tags", [])) & {"remove-cell", "remove-input", "hide-input", "hide-cell"}
