"""The student book and the instructor build (`web.instructor`), the course plan and its slides.

The builds are of a tiny Sphinx project in a temporary folder (MyST-NB with execution off, sphinx-exercise and the
book's extension): one graded problem set and one ordinary chapter, built strictly (``-W -n``) with and without the
instructor switch; then the book's own three problem sets, built the student way, lose every solution.
"""
from __future__ import annotations

import re
import shutil
import textwrap
from pathlib import Path

import pytest
import yaml
from myst_text import FRONT_MATTER

from bkediff_minimal.web.instructor import NOTE, withhold_in_source

ROOT = Path(__file__).resolve().parents[1]
FRONT = FRONT_MATTER
GRADED = FRONT + textwrap.dedent("""\

    # Problem set

    Problems that span the chapters.

    ```{code-cell} ipython3
    statement_setup = "STATEMENT-CODE"
    ```

    ## Problem 1

    ```{exercise} a first problem
    :label: ex-g-1
    Prove PROBLEM-ONE.
    ```

    ```{solution} ex-g-1
    :class: dropdown

    SECRET-ONE, with math $x^2$, a link to {doc}`chapter` and a citation {cite}`ho2020ddpm`.
    ```

    ## Problem 2

    Compute PROBLEM-TWO.

    ```{admonition} Solution
    :class: dropdown
    SECRET-TWO.
    ```

    ```{code-cell} ipython3
    :tags: [hide-cell]
    print("SECRET-CODE")
    ```

    ## Problem 3

    ```{admonition} A hint
    :class: dropdown
    HINT-THREE stays.
    ```

    ```{bibliography}
    :filter: docname in docnames
    ```
    """)
CHAPTER = FRONT + textwrap.dedent("""\

    # A chapter

    See {ref}`ex-g-1` and {ref}`ex-c-1`.

    ```{exercise} a chapter exercise
    :label: ex-c-1
    Show CHAPTER-EXERCISE.
    ```

    ```{solution} ex-c-1
    :class: dropdown
    CHAPTER-SOLUTION.
    ```

    ```{code-cell} ipython3
    print("CHAPTER-CODE")
    ```
    """)
CONF = textwrap.dedent("""\
    project = "tiny"
    extensions = ["myst_nb", "sphinx_exercise", "sphinx_proof", "sphinxcontrib.bibtex",
                  "bkediff_minimal.web.sphinx_book"]
    mathjax_path = "mathjax/tex-chtml.js"
    nb_execution_mode = "off"
    exclude_patterns = ["_build"]
    html_sourcelink_suffix = ""
    bibtex_bibfiles = ["references.bib"]
    myst_enable_extensions = ["amsmath", "dollarmath", "colon_fence"]
    graded_problem_sets = {graded!r}
    """)


def _project(tmp: Path, docs: dict[str, str], graded: list[str]) -> Path:
    src = tmp / "src"
    src.mkdir()
    (src / "conf.py").write_text(CONF.format(graded=graded))
    shutil.copy(ROOT / "book" / "references.bib", src / "references.bib")
    toctree = "\n".join(docs)
    (src / "index.md").write_text(f"# Tiny\n\n```{{toctree}}\n{toctree}\n```\n")
    for name, text in docs.items():
        (src / f"{name}.md").write_text(text)
    return src


def _build(src: Path, out: Path, *args: str) -> tuple[int, str]:
    """sphinx-build in this process; returns the exit status and the warnings."""
    import io

    from sphinx.cmd.build import build_main

    warnings = out / "warnings.txt"
    out.mkdir(parents=True, exist_ok=True)
    rc = build_main(["-b", "html", "-q", "-E", "-w", str(warnings), "-d", str(out / ".doctrees"), *args,
                     str(src), str(out / "html")])
    return rc, warnings.read_text() if warnings.exists() else io.StringIO().getvalue()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny project built three ways: student, instructor by the Sphinx tag, instructor by the variable."""
    tmp = tmp_path_factory.mktemp("instructor")
    src = _project(tmp, {"graded": GRADED, "chapter": CHAPTER}, ["graded"])
    builds = {}
    for kind, args in (("student", []), ("instructor", ["-t", "instructor"])):
        rc, warnings = _build(src, tmp / kind, "-W", "-n", "--keep-going", *args)
        assert rc == 0 and not warnings.strip(), f"{kind} build: exit {rc}\n{warnings}"
        builds[kind] = tmp / kind / "html"
    mp = pytest.MonkeyPatch()
    mp.setenv("BKEDIFF_INSTRUCTOR", "1")
    try:
        rc, warnings = _build(src, tmp / "instructor_env", "-W", "-n", "--keep-going")
    finally:
        mp.undo()
    assert rc == 0 and not warnings.strip(), warnings
    builds["instructor_env"] = tmp / "instructor_env" / "html"
    return builds


SECRETS = ("SECRET-ONE", "SECRET-TWO", "SECRET-CODE")


def _page(html: Path, name: str) -> str:
    return (html / f"{name}.html").read_text()


def test_student_build_withholds_the_graded_solutions(tiny):
    html = tiny["student"]
    page = _page(html, "graded")
    for secret in SECRETS:
        assert secret not in page
    assert page.count(NOTE.split(" (")[0]) == 2  # one note per solution, where the solution was
    for kept in ("PROBLEM-ONE", "PROBLEM-TWO", "STATEMENT-CODE", "HINT-THREE"):  # statements, set-up code, hints
        assert kept in page
    assert "Instructor build" not in page
    assert "Abbeel" not in page  # what only a solution cites is not in the page's bibliography
    # nor in what the page offers for download, nor in the search index
    for download in ("graded.md", "graded.ipynb"):
        text = (html / "_sources" / download).read_text()
        assert "PROBLEM-ONE" in text and not any(s in text for s in SECRETS), download
    assert not any(s in (html / "searchindex.js").read_text() for s in SECRETS)


def test_chapter_exercises_keep_their_solutions_in_both_builds(tiny):
    for kind in ("student", "instructor"):
        page = _page(tiny[kind], "chapter")
        assert "CHAPTER-SOLUTION" in page and "CHAPTER-CODE" in page and NOTE.split(" (")[0] not in page
        assert "CHAPTER-SOLUTION" in (tiny[kind] / "_sources" / "chapter.md").read_text()
        assert 'href="graded.html#ex-g-1"' in page  # the reference to the graded exercise resolves in both


@pytest.mark.parametrize("kind", ["instructor", "instructor_env"])
def test_instructor_build_shows_them_with_a_banner(tiny, kind):
    page = _page(tiny[kind], "graded")
    for secret in (*SECRETS, "PROBLEM-ONE", "HINT-THREE"):
        assert secret in page
    assert "Instructor build" in page and NOTE.split(" (")[0] not in page and "Abbeel" in page
    assert "SECRET-ONE" in (tiny[kind] / "_sources" / "graded.md").read_text()


def test_misnamed_or_empty_graded_set_is_a_warning(tmp_path):
    src = _project(tmp_path, {"chapter": CHAPTER.replace("{ref}`ex-g-1` and ", "")}, ["chapter", "missing"])
    (src / "chapter.md").write_text(CHAPTER.replace("{ref}`ex-g-1` and ", "").replace(
        "```{solution} ex-c-1\n:class: dropdown\nCHAPTER-SOLUTION.\n```\n", ""))
    rc, warnings = _build(src, tmp_path / "out", "-W", "--keep-going")
    assert rc != 0
    assert "'missing', which is not a page of the book" in warnings
    assert "'chapter' has no solution to withhold" in warnings


GRADED_SETS = ["09_problems_theory", "19_problems_pusht", "29_problems_manufacturing"]


def test_the_book_declares_its_graded_problem_sets_once():
    config = yaml.safe_load((ROOT / "_config.yml").read_text())
    assert config["sphinx"]["config"]["graded_problem_sets"] == [f"book/{s}" for s in GRADED_SETS]
    make = (ROOT / "Makefile").read_text()
    target = make.split("\ninstructor-book:", 1)[1].split("\n\n", 1)[0]
    assert "BKEDIFF_INSTRUCTOR=1" in target and "BKEDIFF_BOOK_CACHE=_build/.jupyter_cache/$(PROFILE)" in target
    assert "BKEDIFF_INSTRUCTOR" not in make.split("\nbook:", 1)[1].split("\n\n", 1)[0]


def test_the_books_problem_sets_lose_every_solution_in_the_student_build(tmp_path):
    """The three problem sets as they are, built the student way (not strictly: they link to the rest of the
    book): no solution's text is left on the page or in its downloads, and each solution left a note."""
    docs = {s: (ROOT / "book" / f"{s}.md").read_text() for s in GRADED_SETS}
    src = _project(tmp_path, docs, GRADED_SETS)
    rc, _ = _build(src, tmp_path / "out")
    assert rc == 0
    html = tmp_path / "out" / "html"
    for stem, text in docs.items():
        stripped, n = withhold_in_source(text)
        assert n >= 3
        page, source = _page(html, stem), (html / "_sources" / f"{stem}.md").read_text()
        assert page.count(NOTE.split(" (")[0]) == n and source == stripped
        for block in re.findall(r"```\{(?:solution\}[^\n]*|admonition\} Solution)\n(.*?)\n```", text, re.S):
            # the first words of each solution's first paragraph that is not an option line
            words = next(line for line in block.splitlines() if line.strip() and not line.startswith(":"))
            probe = re.sub(r"[$\\{}`*]", "", words)[:30]
            assert probe not in page and probe not in source, (stem, probe)


def test_the_note_replaces_the_code_cells_after_a_solution_in_the_source():
    """In the source of the theory problem set each solution is followed by its computational part, a folded code
    cell: both go, the set-up cells and every problem's statement stay."""
    text = (ROOT / "book" / "09_problems_theory.md").read_text()
    stripped, n = withhold_in_source(text)
    problems = re.findall(r"^## Problem \d+", text, re.M)
    assert n == len(problems) >= 6 and re.findall(r"^## Problem \d+", stripped, re.M) == problems
    assert stripped.count(NOTE) == n and "{solution}" not in stripped and "{admonition} Solution" not in stripped
    assert ":tags: [hide-cell]" in text and ":tags: [hide-cell]" not in stripped
    assert 'chapter_setup("09_problems_theory"' in stripped


# ------------------------------------------------------------------------------------ the course plan, the slides
def _toc_files() -> list[str]:
    from bkediff_minimal.experiments.chapter import book_chapters

    return book_chapters()


def test_course_plan_covers_every_chapter():
    plan = (ROOT / "book" / "course_plan.md").read_text()
    linked = set(re.findall(r"\{doc\}`([\w./-]+)`", plan))
    pages = [c for c in _toc_files() if c != "course_plan"]
    assert len(pages) > 20 and not [c for c in pages if c not in linked]


def test_twelve_weeks_each_with_slides_in_the_toc():
    plan = (ROOT / "book" / "course_plan.md").read_text()
    toc = yaml.safe_load((ROOT / "_toc.yml").read_text())
    captions = [p["caption"] for p in toc["parts"]]
    slides_part = toc["parts"][captions.index("Slides")]
    assert captions.index("Slides") + 1 == captions.index("Reproduction")
    assert slides_part["chapters"] == [{"glob": "book/slides/week*"}]  # a glob: no toc walker takes them for chapters
    assert sorted(p.stem for p in (ROOT / "book" / "slides").glob("week*")) == [f"week{w:02d}" for w in range(1, 13)]
    labels = set(re.findall(r"^:label: ([\w-]+)", "\n".join(p.read_text() for p in (ROOT / "book").glob("*.md")),
                            re.M))
    for week in range(1, 13):
        slide = f"slides/week{week:02d}"
        assert f"{{doc}}`{slide}`" in plan, slide
        text = (ROOT / "book" / f"{slide}.md").read_text()
        assert "{code-cell}" not in text and not text.startswith("---")  # a plain page: no execution time
        assert 5 <= len(re.findall(r"^## ", text, re.M)) <= 10, slide
        missing = set(re.findall(r"\{ref\}`([\w-]+)`", text)) - labels
        assert not missing, (slide, missing)  # the strict build would fail on them
        docs = re.findall(r"\{doc\}`\.\./([\w./-]+)`", text)
        assert docs and all((ROOT / "book" / f"{d}.md").is_file() for d in docs), slide


def test_chapter_setup_shows_one_line(monkeypatch):
    from bkediff_minimal.experiments.chapter import chapter_line

    line = chapter_line("04_substitutions", "ci")
    assert "\n" not in line and len(line) < 100
    assert line.startswith("Profile ci · fixed seeds · ") and "cores" in line
    assert "about " in line or "not measured" in line
