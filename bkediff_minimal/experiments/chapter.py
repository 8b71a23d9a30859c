"""The first cell of every chapter: which profile it runs in, how to change it, and how long it takes.

Each chapter of the book starts with::

    from bkediff_minimal.experiments.chapter import chapter_setup
    PROFILE = chapter_setup("02_mercer_spectra", profile=None)

`chapter_setup` prints the profile the chapter runs in and where it comes from (``BKEDIFF_PROFILE`` when the
kernel started, or the ``profile=`` argument), how to change it, and the chapter's wall time in the ``ci`` and
``book`` profiles as measured by ``benchmarks/chapter_times.py`` and recorded in ``results/chapter_times.json``
(with the machine, date and commit of each measurement). A chapter without a measurement says so. A reader sees
one line of it (`chapter_line`: profile, seeds, machine, time); in a notebook the rest is folded under that line
(an HTML ``<details>``), elsewhere it is printed below it.

``profile="ci"`` (or any profile name) sets ``BKEDIFF_PROFILE`` in this kernel, so every later cell of the chapter
uses it (every config reads the variable when it is built); ``profile=None`` restores the value the kernel was
started with. After changing it, run all cells again.

`execute_chapter` runs a chapter the way JupyterLab does (jupytext reads the MyST file into a notebook, a
``python3`` kernel executes it with the chapter's folder as working directory); the timing script and the tests
use it.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import time
from pathlib import Path
from typing import Any

from ..paths import repo_root, results_root
from .config import DEFAULT_PROFILE, PROFILES, current_profile
from .machine import machine_description

TIMED_PROFILES = ("ci", "book")
TIMES_FILE = "chapter_times.json"

# BKEDIFF_PROFILE as the kernel found it when this module was first imported: `profile=None` goes back to it.
_STARTED_WITH = os.environ.get("BKEDIFF_PROFILE")


# ------------------------------------------------------------------------------------------------- recorded times
def times_path() -> Path:
    """``results/chapter_times.json`` (under ``BKEDIFF_RESULTS`` when that is set)."""
    return results_root() / TIMES_FILE


def load_times(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """The recorded chapter times: ``{"chapters": {stem: {profile: entry}}}``; empty when there are none."""
    path = Path(path) if path is not None else times_path()
    if not path.exists():
        return {"chapters": {}}
    data = json.loads(path.read_text())
    data.setdefault("chapters", {})
    return data


def record_time(chapter: str, profile: str, entry: dict[str, Any], path: str | os.PathLike | None = None) -> Path:
    """Store one measurement (`entry` holds at least ``seconds``) for `chapter` in `profile`; others are kept."""
    if profile not in PROFILES:
        raise ValueError(f"profile={profile!r} is not a profile; expected one of {', '.join(PROFILES)}")
    if not (isinstance(entry.get("seconds"), (int, float)) and entry["seconds"] >= 0):
        raise ValueError("a chapter time needs a non-negative 'seconds'")
    path = Path(path) if path is not None else times_path()
    data = load_times(path)
    data["about"] = ("Wall time of each chapter executed as a notebook (jupytext + a python3 kernel, as in "
                     "JupyterLab), per profile: 'seconds' from an empty artifact cache, 'cached_seconds' for the "
                     "same chapter run again in a fresh kernel on the cache the first run left. Written by "
                     "benchmarks/chapter_times.py; read by the first cell of each chapter.")
    data["chapters"].setdefault(chapter, {})[profile] = entry
    data["chapters"] = dict(sorted(data["chapters"].items()))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")
    os.replace(tmp, path)
    return path


def format_duration(seconds: float) -> str:
    """``12 s``, ``4 min 05 s``, ``1 h 02 min``."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {(s % 3600) // 60:02d} min"


def _time_line(profile: str, entry: dict[str, Any] | None, current: str) -> str:
    mark = "*" if profile == current else " "
    if entry is None or entry.get("seconds") is None:
        note = f" ({entry['note']})" if entry and entry.get("note") else ""
        return f" {mark}{profile:5s} not measured yet{note}"
    text = format_duration(entry["seconds"])
    if entry.get("cached_seconds") is not None:
        text += f"; again, from its cache, {format_duration(entry['cached_seconds'])}"
    cores = (entry.get("machine") or {}).get("cores")
    on = f"{cores} cores, " if cores is not None and cores != 2 else ""
    line = (f" {mark}{profile:5s} {text}   ({on}measured {entry.get('date', '?')[:10]}, "
            f"commit {entry.get('commit', '?')})")
    load = max([*(entry.get("load_average_before") or [0])[:1], *(entry.get("load_average_after") or [0])[:1]])
    if cores and load > cores + 0.5 and entry.get("cpu_seconds") is not None:
        line += (f"\n        on a busy machine (load {load:.1f}): the kernel's CPU time was "
                 f"{format_duration(entry['cpu_seconds'])}")
    return line


def chapter_header(chapter: str, profile: str, source: str, times: dict[str, Any] | None = None) -> str:
    """The text `chapter_setup` prints (see the module docstring)."""
    times = load_times() if times is None else times
    entries = times.get("chapters", {}).get(chapter, {})
    other = "ci" if profile != "ci" else "book"
    lines = [
        f"Chapter {chapter} runs in profile {profile!r} ({source}).",
        f'To change it: chapter_setup("{chapter}", profile="{other}") in this cell, then run all cells',
        f"again; or start Jupyter with BKEDIFF_PROFILE={other} (make lab PROFILE={other}).",
        "Time of the whole chapter on 2 CPU cores (* = this profile), from an empty artifact cache:",
    ]
    lines += [_time_line(p, entries.get(p), profile) for p in TIMED_PROFILES]
    if profile not in TIMED_PROFILES:
        lines.append(f" *{profile:5s} not measured: chapter times are measured in {' and '.join(TIMED_PROFILES)}")
    machines = sorted({(e.get("machine") or {}).get("cpu") for e in entries.values()} - {None})
    if machines:
        lines.append(f"Measured on {', '.join(machines)} by benchmarks/chapter_times.py (results/{TIMES_FILE}).")
        here = machine_description().get("cpu")
        if here and here not in machines:  # a time is the recording machine's: say that this one is another
            lines.append(f"This machine is another ({here}): its times may differ.")
    else:
        lines.append(f"benchmarks/chapter_times.py measures a chapter's times into results/{TIMES_FILE}.")
    return "\n".join(lines)


def times_table(times: dict[str, Any] | None = None, chapters: list[str] | None = None) -> str:
    """Every chapter's recorded times in both profiles, as the chapters print them (a Markdown table); by default
    the chapters of `_toc.yml` that run code."""
    times = load_times() if times is None else times
    chapters = code_chapters() if chapters is None else chapters
    rows = ["| chapter | " + " | ".join(f"`{p}`: empty cache | `{p}`: again" for p in TIMED_PROFILES) + " |",
            "|---|" + "---|---|" * len(TIMED_PROFILES)]
    for ch in chapters:
        cells = []
        for p in TIMED_PROFILES:
            e = times.get("chapters", {}).get(ch, {}).get(p)
            if e is None or e.get("seconds") is None:
                cells += ["not measured yet", ""]
            else:
                again = e.get("cached_seconds")
                cells += [format_duration(e["seconds"]), "" if again is None else format_duration(again)]
        rows.append(f"| {ch} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def chapter_setup(chapter: str, profile: str | None = None, *, quiet: bool = False) -> str:
    """Set this kernel's profile for the chapter, show the chapter's header, and return the profile.

    The header shows as one line (`chapter_line`) with the rest (`chapter_header`) folded under it in a notebook,
    printed under it elsewhere.

    `profile=None` keeps (or restores) ``BKEDIFF_PROFILE`` as the kernel was started with it (default ``book``);
    a profile name sets ``BKEDIFF_PROFILE`` in this kernel, so every config built afterwards uses it.
    """
    if profile is not None:
        if profile not in PROFILES:
            raise ValueError(f"profile={profile!r} is not a profile; expected one of {', '.join(PROFILES)}")
        os.environ["BKEDIFF_PROFILE"] = profile
        source = "set in this cell"
    else:
        if _STARTED_WITH is None:
            os.environ.pop("BKEDIFF_PROFILE", None)
        else:
            os.environ["BKEDIFF_PROFILE"] = _STARTED_WITH
        source = ("from BKEDIFF_PROFILE" if (_STARTED_WITH or "").strip()
                  else f"the default, {DEFAULT_PROFILE!r}: BKEDIFF_PROFILE is not set")
    name = current_profile()
    if not quiet:
        _show_setup(chapter_line(chapter, name), chapter_header(chapter, name, source))
    return name


def short_machine(cpu: str | None, cores: int | None = None) -> str:
    """``Intel Xeon, 2 cores`` for ``Intel(R) Xeon(R) Processor`` on 2 cores: the CPU model without trademarks,
    core counts, clock and the words "CPU"/"Processor"."""
    name = re.sub(r"\((R|TM|r|tm)\)|\bCPU\b|\bProcessor\b|\b\d+-Core\b|@.*$", " ", cpu or "") if cpu else ""
    name = " ".join(name.split()) or "unknown CPU"
    return f"{name}, {cores} cores" if cores else name


def chapter_line(chapter: str, profile: str, times: dict[str, Any] | None = None) -> str:
    """The one line `chapter_setup` shows (`chapter_header` folded under it, with where the profile comes from and
    how to change it): the profile, the seeds, this machine, and the chapter's recorded time in this profile (with
    the machine that measured it where that is another). About 80 characters: one line of the book's main column at
    1280 px."""
    times = load_times() if times is None else times
    entry = times.get("chapters", {}).get(chapter, {}).get(profile)
    info = machine_description()
    here = short_machine(info.get("cpu"), info.get("cores"))
    if entry is None or entry.get("seconds") is None:
        when = "time not measured yet" if profile in TIMED_PROFILES else f"time not measured in {profile}"
    else:
        when = f"about {format_duration(entry['seconds'])}"
        rec = entry.get("machine") or {}
        cores = rec.get("cores") if rec.get("cores") != info.get("cores") else None
        if rec.get("cpu") != info.get("cpu"):
            when += f" (timed on {short_machine(rec.get('cpu'), cores)})"
        elif cores:
            when += f" (timed on {cores} cores)"
    return f"Profile {profile} · fixed seeds · {here} · {when}"


def _show_setup(line: str, details: str) -> None:
    """In a notebook kernel (JupyterLab, the book's execution): one output whose HTML is `line` with `details`
    folded under it (a ``<details>`` element; plain text frontends get both). Elsewhere: both, printed."""
    try:
        from IPython import get_ipython
    except ImportError:
        get_ipython = None  # noqa: N806
    shell = get_ipython() if get_ipython is not None else None
    if shell is None or getattr(shell, "kernel", None) is None:
        print(line, details, sep="\n")
        return
    from html import escape

    from IPython.display import display

    html = (f'<details class="bkediff-chapter-setup"><summary style="font-size: 0.9em">{escape(line)}</summary>'
            f'<pre style="white-space: pre-wrap; margin: 0.3em 0 0 1.2em">{escape(details)}</pre></details>')
    display({"text/plain": f"{line}\n{details}", "text/html": html}, raw=True)


# ------------------------------------------------------------------------------------------------ the chapters
def book_chapters() -> list[str]:
    """Stems of the chapters of `_toc.yml`, in book order."""
    import yaml

    toc = yaml.safe_load((repo_root() / "_toc.yml").read_text())
    files = [toc["root"]]

    def walk(node: dict) -> None:
        for key in ("chapters", "sections", "parts"):
            for item in node.get(key, []) or []:
                if "file" in item:
                    files.append(item["file"])
                walk(item)

    walk(toc)
    return [Path(f).stem for f in files]


def code_chapters() -> list[str]:
    """The chapters of `_toc.yml` that run code (not the notation, glossary, ... pages), in book order."""
    return [ch for ch in book_chapters() if any(c.cell_type == "code" for c in read_chapter(ch).cells)]


def chapter_path(chapter: str) -> Path:
    """``book/<chapter>.md`` of the checkout (a stem or a path)."""
    p = Path(chapter)
    if p.suffix == ".md" and p.exists():
        return p.resolve()
    return repo_root() / "book" / f"{p.stem}.md"


def read_chapter(chapter: str):
    """The chapter as a notebook (nbformat v4), read by jupytext with the repository's jupytext config."""
    import jupytext

    path = chapter_path(chapter)
    return jupytext.read(path, config=jupytext.config.load_jupytext_config(path))


def execute_chapter(chapter: str, profile: str, *, artifacts: str | os.PathLike | None = None,
                    notebook=None, timeout: int = 3600, env: dict[str, str] | None = None) -> dict[str, Any]:
    """Run a chapter through a fresh ``python3`` kernel in `profile`, as JupyterLab does; returns its timing.

    The kernel starts in the chapter's folder with ``BKEDIFF_PROFILE=profile`` (and ``BKEDIFF_ARTIFACTS``
    when `artifacts` is given). `notebook` (an nbformat notebook, e.g. what the lab server returned) replaces
    reading the file. Raises ``nbclient.exceptions.CellExecutionError`` when a cell fails. Returns
    ``{"seconds", "cpu_seconds", "notebook"}``: wall time from the kernel's start to the last cell's end, CPU time
    of the kernel and its workers (None where it cannot be read), and the executed notebook.
    """
    from nbclient import NotebookClient

    if profile not in PROFILES:
        raise ValueError(f"profile={profile!r} is not a profile; expected one of {', '.join(PROFILES)}")
    nb = read_chapter(chapter) if notebook is None else notebook
    kernel = (nb.metadata.get("kernelspec") or {}).get("name", "python3")
    saved = dict(os.environ)
    os.environ.update({"BKEDIFF_PROFILE": profile, **(env or {})})
    if artifacts is not None:
        os.environ["BKEDIFF_ARTIFACTS"] = str(artifacts)
    cpu: dict[str, float | None] = {"seconds": None}
    try:
        client = NotebookClient(nb, kernel_name=kernel, timeout=timeout, allow_errors=False,
                                resources={"metadata": {"path": str(chapter_path(chapter).parent)}})
        client.on_cell_complete = lambda **_: cpu.update(seconds=_kernel_cpu_seconds(client))
        t0 = time.perf_counter()
        client.execute()
        seconds = time.perf_counter() - t0
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return {"seconds": seconds, "cpu_seconds": cpu["seconds"], "notebook": nb}


CORES_ENV = "BKEDIFF_CORES_FILE"


def cores_in_use(n: int) -> None:
    """Tell the book's scheduler (`web.execution.execute_book`) that this chapter now keeps `n` cores busy.

    A chapter that runs several processes (chapter 11 trains its two live policies side by side) takes that many
    slots when it starts (`web.execution.SLOTS`); when its parallel part ends it calls ``cores_in_use(1)``, and
    the scheduler starts the next chapter beside it instead of leaving a core idle for the rest of it. The
    scheduler names the file to write in ``BKEDIFF_CORES_FILE``; elsewhere (a chapter run by hand, a test) this
    does nothing.
    """
    path = os.environ.get(CORES_ENV)
    if not path:
        return
    tmp = f"{path}.{os.getpid()}.tmp"
    Path(tmp).write_text(str(max(1, int(n))))
    os.replace(tmp, path)  # the scheduler never reads a half-written number


def _kernel_cpu_seconds(client) -> float | None:
    """CPU time of the kernel process and its worker processes so far (None where it cannot be read)."""
    try:
        import psutil

        proc = psutil.Process(client.km.provisioner.process.pid)
        t = proc.cpu_times()
        total = t.user + t.system + t.children_user + t.children_system  # children: those already finished
        for child in proc.children(recursive=True):  # and those still running
            try:
                c = child.cpu_times()
                total += c.user + c.system
            except psutil.Error:
                pass
        return total
    except Exception:  # no psutil, another provisioner, the kernel already gone
        return None


def git_state() -> dict[str, Any]:
    """Short commit of the checkout and whether the chapters or the library differ from it."""
    root = repo_root()
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10).stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "book", "bkediff_minimal"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except Exception:  # a copy of the sources without git
        return {"commit": "unknown", "tree_modified": None}
    return {"commit": commit, "tree_modified": bool(dirty)}
