"""The rendered book in a real browser (headless Debian Chromium, driven by Playwright), offline.

* `test_built_site`: every page of the built book (``_build/html``) passes `bkediff_minimal.web.browser_check`; a
  screenshot of each page goes to ``_build/screenshots/``. It runs in ``make browser`` (part of ``make test``, after
  the strict build), which sets ``BKEDIFF_BROWSER_SITE``; a plain ``pytest tests`` skips it.
* The tests of the test: small pages, each broken in one way (a formula MathJax cannot typeset, raw LaTeX, a missing
  image, a request off the machine, ...), are each caught, and a clean page passes.

Without Chromium (``/usr/bin/chromium``) every test here is skipped with a one-line reason.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from bkediff_minimal.web import browser_check

ROOT = Path(__file__).resolve().parents[1]
_why = browser_check.unavailable_reason()
pytestmark = pytest.mark.skipif(_why is not None, reason=f"browser test skipped: {_why}")


def _chapter_pages() -> list[str]:
    """The html pages of the chapters of _toc.yml, in book order (the root chapter first)."""
    from bkediff_minimal.experiments.chapter import book_chapters

    return [f"book/{stem}.html" for stem in book_chapters()]


def test_built_site():
    site = os.environ.get("BKEDIFF_BROWSER_SITE")
    if not site:
        pytest.skip("the built-site check runs in `make browser` (after the strict build), which sets "
                    "BKEDIFF_BROWSER_SITE")
    site = (ROOT / site).resolve()
    assert (site / "index.html").is_file(), f"no built book under {site}: build it first (make strict-book)"
    chapters = _chapter_pages()
    shots = site.parent / "screenshots"
    # The introduction (the root) and the report (the last chapter) teach nothing and have no learning goals; every
    # other chapter shows code only below its goals.
    exempt = ("index.html", "genindex.html", "search.html", chapters[0], chapters[-1])
    res = browser_check.check_site(site, screenshots=shots, download_pages=tuple(chapters), goals_exempt=exempt)
    print(res.summary())
    checked = {p.path for p in res.pages}
    assert set(chapters) <= checked, f"chapters not checked: {sorted(set(chapters) - checked)}"
    assert res.downloads_checked >= 2 * len(chapters)
    for p in res.pages:
        if p.path in chapters:
            assert p.screenshot is not None and p.screenshot.is_file(), p.path
    assert not res.problems, f"{len(res.problems)} problems in the rendered book:\n" + "\n".join(res.problems)


# --- the test of the test ----------------------------------------------------------------------------------------

_MATHJAX = """<script>window.MathJax = {tex: {macros: {R: "\\\\mathbb{R}"}}};</script>
<script defer src="mathjax/tex-chtml.js"></script>"""

# sphinx-togglebutton's script, as a built page loads it (the chapters' solutions are toggle admonitions)
_TOGGLE = """<script>let toggleHintShow = 'Click to show'; let toggleHintHide = 'Click to hide';
let toggleOpenOnPrint = 'true'; var togglebuttonSelector = '.toggle, .admonition.dropdown';</script>
<script src="togglebutton.js"></script>"""

GOOD = f"""<!doctype html><html><head><title>good</title>{_MATHJAX}{_TOGGLE}</head><body><main>
<h1 id="top">A clean page</h1>
<div class="admonition"><p class="admonition-title">Learning goals</p><p>Read it.</p></div>
<p>Inline <span class="math notranslate nohighlight">\\(x \\in \\R^d\\)</span> and display</p>
<div class="math notranslate nohighlight">\\[ \\sum_{{k \\ge 1}} \\lambda_k \\xi_k e_k \\]</div>
<div class="cell"><div class="cell_input"><pre>import numpy as np
x = np.ones(3)</pre></div></div>
<img src="dot.png" alt="a black dot">
<figure><img src="dot.png" alt=""><figcaption>A dot with a caption.</figcaption></figure>
<details><summary>Solution</summary><p>The answer.</p></details>
<div class="admonition dropdown"><p class="admonition-title">Solution (a toggle)</p><p>Also the answer.</p></div>
<p><a href="#top">up</a> <a href="other.html#there">the other page</a></p>
</main></body></html>"""

OTHER = """<!doctype html><html><head><title>other</title></head><body><main>
<h1 id="there">The other page</h1><p><a href="good.html">back</a></p></main></body></html>"""

# name -> (page body inside <main>, extra head, the text of the problem the check must report)
BROKEN = {
    "raw_latex": ('<p>No MathJax here: <span class="math">\\(x^2\\)</span></p>', "", "untypeset"),
    "tex_error": ('<p><span class="math">\\(x^2^3\\)</span></p>', _MATHJAX, "MathJax"),
    "undefined_macro": ('<p><span class="math">\\(\\notamacro x\\)</span></p>', _MATHJAX, "could not typeset"),
    "missing_image": ('<img src="nothere.png" alt="a plot">', "", "image does not load"),
    "no_alt": ('<img src="dot.png">', "", "without alt text"),
    "file_name_alt": ('<img src="dot.png" alt="dot.png">', "", "without alt text"),
    "offsite_script": ("<p>text</p>", '<script src="https://cdn.example.invalid/lib.js"></script>',
                       "request off the machine"),
    "offsite_font": ("<p>text</p>", '<link rel="stylesheet" href="https://fonts.example.invalid/css?family=X">',
                     "request off the machine"),
    "console_error": ('<script>console.error("boom")</script>', "", "console error: boom"),
    "script_error": ("<script>undefinedFunction()</script>", "", "uncaught"),
    "broken_link": ('<a href="missing.html">gone</a>', "", "broken link: missing.html"),
    "broken_anchor": ('<a href="other.html#nowhere">gone</a>', "", "broken anchor: other.html#nowhere"),
    "stuck_dropdown": ('<details ontoggle="this.open = false"><summary>Solution</summary><p>x</p></details>', "",
                       "dropdown does not open"),
    "dead_toggle": ('<div class="admonition dropdown"><p class="admonition-title">Solution</p><p>x</p></div>', "",
                    "no toggle button"),
    "wide_table": ('<div style="overflow-x:auto"><table style="width:2400px"><tr><td>id</td><td>status</td></tr>'
                   "</table></div>", "", "past the main column"),
    "long_first_cell": ('<div class="admonition"><p class="admonition-title">Learning goals</p></div>'
                        '<div class="cell"><div class="cell_input"><pre>' + "\n".join(f"x{i} = {i}" for i in range(20))
                        + "</pre></div></div>", "", "first visible code cell has 20 lines"),
    "code_above_goals": ('<div class="cell"><div class="cell_input"><pre>import os</pre></div></div>'
                         '<div class="admonition"><p class="admonition-title">Learning goals</p></div>', "",
                         "before the learning goals"),
}

# a 4 x 4 black PNG
_DOT = bytes.fromhex("89504e470d0a1a0a0000000d4948445200000004000000040806000000a9f19e7e0000001149444154789c636060"
                     "60f8cf400c0c6300003f7c05fb2f8d7e4f0000000049454e44ae426082")


@pytest.fixture(scope="module")
def broken_site(tmp_path_factory):
    site = tmp_path_factory.mktemp("site")
    (site / "mathjax").symlink_to(browser_check_mathjax(), target_is_directory=True)
    (site / "dot.png").write_bytes(_DOT)
    import sphinx_togglebutton

    (site / "togglebutton.js").symlink_to(Path(sphinx_togglebutton.__file__).parent / "_static" / "togglebutton.js")
    (site / "good.html").write_text(GOOD)
    (site / "other.html").write_text(OTHER)
    for name, (body, head, _) in BROKEN.items():
        (site / f"{name}.html").write_text(f"<!doctype html><html><head><title>{name}</title>{head}</head>"
                                           f"<body><main>{body}</main></body></html>")
    pages = ["good.html", "other.html"] + [f"{n}.html" for n in BROKEN]
    res = browser_check.check_site(site, pages=pages, goals_exempt=(), log=lambda *a: None)
    return {p.path: p for p in res.pages}


def browser_check_mathjax() -> Path:
    from bkediff_minimal.web.sphinx_book import mathjax_source

    return mathjax_source()


def test_clean_page_passes(broken_site):
    assert broken_site["good.html"].problems == []
    assert broken_site["other.html"].problems == []


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_broken_page_is_caught(broken_site, name):
    problems = broken_site[f"{name}.html"].problems
    expected = BROKEN[name][2]
    assert any(expected in p for p in problems), f"{name}: expected a problem with {expected!r}, got {problems}"


def test_offsite_requests_never_leave(broken_site):
    """The blocked request is reported once per page, and the page still renders (it was aborted, not hung)."""
    problems = broken_site["offsite_script.html"].problems
    assert [p for p in problems if "off the machine" in p] == [
        "request off the machine (blocked): https://cdn.example.invalid/lib.js"]
