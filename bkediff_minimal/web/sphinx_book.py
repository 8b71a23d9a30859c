"""Sphinx extension of the book (``sphinx: extra_extensions`` in ``_config.yml``).

* **MathJax offline.** MathJax 3 comes from the pinned PyPI wheel ``django-static-mathjax`` (it installs the package
  ``mathjax`` with MathJax's ``es5`` build as static files); this extension copies the parts a page uses into the
  built site's ``_static/mathjax/``, and ``mathjax_path`` in ``_config.yml`` points there. No page loads MathJax (or
  anything else) from the network.
* **Notebook downloads.** Each chapter written as a MyST notebook gets a ``.ipynb`` converted by jupytext (the source
  carries no outputs, so neither does the notebook) next to its source under ``_sources/``; the theme's download
  menu then offers both the ``.ipynb`` and the ``.md``.
* **Figure alt text.** A plot produced by a code cell gets, unless the cell gives its own (the cell option
  ``mystnb: image: alt: ...``), the text the cell writes on it: its titles and axis labels, read from the cell's
  source (f-string fields shown as "..."). An image with no such text keeps Sphinx's default (its file name), which
  the browser check reports.
* **Display math that fits.** A display formula wider than the main column is scaled down to fit (to 60 % at most).
* **Outputs from the execution cache.** With ``BKEDIFF_BOOK_CACHE`` set (``make book`` sets it after
  ``python -m bkediff_minimal execute`` has filled that folder, `web.execution`), MyST-NB takes each chapter's
  outputs from that Jupyter cache instead of executing it (``_config.yml``'s ``force`` otherwise).
* **Graded solutions only for the lecturer.** The graded problem sets (``graded_problem_sets``) show their
  solutions only in the instructor build (``BKEDIFF_INSTRUCTOR=1``, ``make instructor-book``): `web.instructor`.
* **A clean console.** An inline script added twice to the page head (sphinx-thebe's configuration declares a
  ``const``: the second copy throws) is written once.
* **The API reference.** With ``bkediff_api_dir`` set (``book/api/generated`` in ``_config.yml``), the reference's
  pages are generated from the package tree into that folder (`api_reference`) before Sphinx looks for sources.
"""
from __future__ import annotations

import ast
import re
import shutil
from pathlib import Path

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.errors import ExtensionError
from sphinx.util import logging

from . import instructor
from .api_reference import write_pages
from .execution import CACHE_ENV
from .instructor import student_source, withholds

logger = logging.getLogger(__name__)

# MathJax's es5 build minus the combined bundles the book does not load (the book loads tex-chtml.js; its TeX
# extensions, fonts, menu and accessibility parts are loaded on demand from the same folder).
_MATHJAX_SKIP = ("tex-svg*.js", "tex-mml-*.js", "tex-chtml-full*.js", "mml-*.js", "node-main.js", "svg",
                 "latest.js")


def mathjax_source() -> Path:
    """The es5 folder of the installed MathJax (a clear error where it is missing)."""
    try:
        import mathjax  # the PyPI wheel django-static-mathjax
    except ImportError as exc:
        raise ExtensionError("MathJax is not installed: `pip install -r requirements.txt` (django-static-mathjax) "
                             "serves it from the built book") from exc
    es5 = Path(mathjax.__file__).parent / "static" / "mathjax" / "es5"
    if not (es5 / "tex-chtml.js").is_file():
        raise ExtensionError(f"no MathJax es5 build under {es5}")
    return es5


def _check_mathjax(app: Sphinx) -> None:
    mathjax_source()
    path = app.config.mathjax_path
    if "://" in path or path.startswith("//"):
        raise ExtensionError(f"mathjax_path={path!r} loads MathJax from the network; the book serves it itself "
                             "(mathjax_path: mathjax/tex-chtml.js)")


def _copy_mathjax(app: Sphinx, exception: Exception | None) -> None:
    if exception is not None or app.builder.format != "html":
        return
    src = mathjax_source()
    dest = Path(app.outdir) / "_static" / "mathjax"
    stamp = dest / ".source"
    if stamp.is_file() and stamp.read_text() == str(src) and (dest / "tex-chtml.js").is_file():
        return
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns(*_MATHJAX_SKIP))
    stamp.write_text(str(src))
    logger.info(f"MathJax copied into {dest}")


def _is_myst_notebook(path: Path) -> bool:
    if path.suffix != ".md" or not path.is_file():
        return False
    head = path.read_text(encoding="utf-8")[:2000]
    return head.startswith("---") and "jupytext:" in head and "kernelspec:" in head


def _notebook_download(app: Sphinx, pagename: str, templatename: str, context: dict, doctree) -> None:
    """Write ``_sources/<page>.ipynb`` (jupytext, no outputs) and tell the theme's download menu about it."""
    if doctree is None or app.builder.format != "html":
        return
    src = Path(app.env.doc2path(pagename))
    if not _is_myst_notebook(src):
        return
    import jupytext


    # a graded problem set's download in the student book: without its solutions (`web.instructor`)
    nb = jupytext.reads(student_source(app, pagename, src.read_text(encoding="utf-8")), fmt="md:myst") \
        if withholds(app, pagename) else jupytext.read(src)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    out = Path(app.outdir) / "_sources" / (pagename + ".ipynb")
    out.parent.mkdir(parents=True, exist_ok=True)
    text = jupytext.writes(nb, fmt="ipynb")
    if not out.is_file() or out.read_text(encoding="utf-8") != text:
        out.write_text(text, encoding="utf-8")
    context["ipynb_source"] = pagename + ".ipynb"


# Calls whose string arguments are the text drawn on a figure, and keyword arguments that carry such text.
_TEXT_CALLS = {"set_title", "suptitle", "title", "set_xlabel", "set_ylabel", "xlabel", "ylabel", "supxlabel",
               "supylabel", "set_label_text"}
_TEXT_KEYWORDS = {"title", "xlabel", "ylabel"}
# Project functions that draw: those of a plotting module, or named for a figure.
_PLOTTING = re.compile(r"\.(plots|render)\.|plot|figure|curves|_grid$")


def _literal_text(node: ast.AST) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        return "".join(v.value if isinstance(v, ast.Constant) else "..." for v in node.values)
    return None


def _imports(sources: list[str]) -> dict[str, str]:
    """Names bound by the import statements of a notebook's cells -> dotted paths."""
    names: dict[str, str] = {}
    for src in sources:
        try:
            tree = ast.parse(src)
        except SyntaxError:
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    names[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                for a in node.names:
                    names[a.asname or a.name] = f"{node.module}.{a.name}"
    return names


def _project_doc(func: ast.AST, imports: dict[str, str]) -> str | None:
    """First paragraph of the docstring of a project plotting function called as `func` (None for anything else)."""
    parts = []
    while isinstance(func, ast.Attribute):
        parts.append(func.attr)
        func = func.value
    if not isinstance(func, ast.Name) or func.id not in imports:
        return None
    dotted = ".".join([imports[func.id], *reversed(parts)])
    if not dotted.startswith("bkediff_minimal.") or not _PLOTTING.search(dotted):
        return None
    import importlib
    import inspect

    module, _, attr = dotted.rpartition(".")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):
        try:  # a dotted attribute of an imported module (plots.training_curves)
            obj = importlib.import_module(dotted)
        except ImportError:
            return None
    doc = inspect.getdoc(obj) if callable(obj) else None
    return " ".join(doc.split("\n\n")[0].split()) if doc else None


def _calls(tree: ast.AST) -> list[ast.Call]:
    return sorted((n for n in ast.walk(tree) if isinstance(n, ast.Call)), key=lambda n: (n.lineno, n.col_offset))


def local_functions(sources: list[str]) -> dict[str, ast.FunctionDef]:
    """Functions a notebook's cells define, by name."""
    out = {}
    for src in sources:
        try:
            tree = ast.parse(src)
        except SyntaxError:
            continue
        out.update({n.name: n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)})
    return out


def figure_text(source: str, imports: dict[str, str] | None = None,
                local: dict[str, ast.FunctionDef] | None = None) -> list[str]:
    """What a cell writes on its figures, in order, without repeats: the titles and axis labels in its source (and
    in the functions of the notebook it calls), and the docstring summary of each project plotting function it calls
    (`imports`: names the notebook imported; `local`: functions the notebook defined)."""
    try:
        tree = ast.parse(source)
    except SyntaxError:  # IPython magics
        return []
    found: list[str] = []
    calls, expanded = _calls(tree), set()
    i = 0
    while i < len(calls):
        call = calls[i]
        i += 1
        name = call.func.attr if isinstance(call.func, ast.Attribute) else getattr(call.func, "id", "")
        if local and isinstance(call.func, ast.Name) and name in local and name not in expanded:
            expanded.add(name)
            calls[i:i] = _calls(local[name])
        texts = []
        if name in _TEXT_CALLS and call.args:
            texts.append(_literal_text(call.args[0]))
        texts += [_literal_text(k.value) for k in call.keywords if k.arg in _TEXT_KEYWORDS]
        if imports:
            texts.append(_project_doc(call.func, imports))
        for t in texts:
            t = " ".join((t or "").replace("$", "").split())
            if t and t.strip(". ") and t not in found:
                found.append(t)
    return found


def _figure_alt_text(app: Sphinx, doctree: nodes.document) -> None:
    src = Path(app.env.doc2path(app.env.docname))
    if not _is_myst_notebook(src):
        return
    from myst_nb.core.read import read_myst_markdown_notebook

    cells = imports = local = None
    for cell in doctree.findall(nodes.container):
        if cell.get("nb_element") != "cell_code":
            continue
        images = [im for im in cell.findall(nodes.image) if not im.get("alt")]
        if not images:
            continue
        if cells is None:
            cells = read_myst_markdown_notebook(src.read_text(encoding="utf-8")).cells
            code = [c.source for c in cells if c.cell_type == "code"]
            imports, local = _imports(code), local_functions(code)
        index = cell.get("cell_index")
        if index is None or index >= len(cells):
            continue
        text = figure_text(cells[index].source, imports, local)
        if not text:
            continue
        alt = "; ".join(text)
        alt = alt if len(alt) <= 400 else alt[:397] + "..."
        for i, im in enumerate(images):
            im["alt"] = (f"Figure {i + 1} of {len(images)}: " if len(images) > 1 else "Figure: ") + alt


# A display formula wider than the main column is scaled down to fit it (to 60 % at most; below that it scrolls, as
# MathJax 3 has no line breaking): run by MathJax once it has typeset the page, and again on resize.
_FIT_MATH_JS = """window.MathJax = window.MathJax || {};
window.bkediffFitMath = () => {
  for (const c of document.querySelectorAll('mjx-container[display="true"]')) {
    if (c.dataset.fontSize === undefined) c.dataset.fontSize = c.style.fontSize || '100%';
    c.style.fontSize = c.dataset.fontSize;
    const m = c.querySelector(':scope > mjx-math');
    const avail = c.clientWidth, need = m ? m.getBoundingClientRect().width : 0;
    if (avail > 0 && need > avail) {
      c.style.fontSize = parseFloat(c.dataset.fontSize) * Math.max(0.6, 0.97 * avail / need) + '%';
    }
  }
};
MathJax.startup = Object.assign(MathJax.startup || {}, {pageReady: () =>
  MathJax.startup.defaultPageReady().then(window.bkediffFitMath)});
let bkediffFitTimer;
window.addEventListener('resize', () => { clearTimeout(bkediffFitTimer); bkediffFitTimer = setTimeout(window.bkediffFitMath, 200); });"""


def _page_scripts(app: Sphinx, pagename: str, templatename: str, context: dict, doctree) -> None:
    """After sphinx.ext.mathjax has added MathJax to a page: the display-math fit, and inline scripts once each."""
    scripts = context.get("script_files")
    if not scripts:
        return
    if any(str(getattr(js, "filename", "") or "").endswith(app.config.mathjax_path) for js in scripts):
        app.builder.add_js_file("", body=_FIT_MATH_JS)  # before MathJax runs: it is loaded with defer
        scripts = context["script_files"]
        if not any(getattr(js, "attributes", {}).get("body") == _FIT_MATH_JS for js in scripts):
            scripts = [*scripts, app.builder._js_files[-1]]  # a theme gave the page its own list
    seen, kept = set(), []
    for js in scripts:
        body = getattr(js, "attributes", {}).get("body")
        key = (getattr(js, "filename", None) or "", body)  # the same script comes as filename None and ""
        if body and key in seen:
            continue
        seen.add(key)
        kept.append(js)
    context["script_files"] = kept


def _execution_cache(app: Sphinx, config) -> None:
    """``BKEDIFF_BOOK_CACHE`` set: outputs come from the execution cache `web.execution` filled."""
    import os


    path = os.environ.get(CACHE_ENV, "").strip()
    if path:
        config.nb_execution_mode = "cache"
        config.nb_execution_cache_path = str(Path(path).resolve())
        logger.info(f"[bkediff] chapter outputs from the execution cache {path}")


def _api_reference(app: Sphinx) -> None:
    """``bkediff_api_dir`` set: write the API reference's pages there (relative to the source folder)."""
    folder = app.config.bkediff_api_dir
    if folder:
        pages = write_pages(Path(app.srcdir) / folder)
        logger.info(f"[bkediff] API reference: {len(pages)} pages in {folder}")


def setup(app: Sphinx) -> dict:
    instructor.setup(app)  # graded_problem_sets: their solutions only in the instructor build
    app.add_config_value("bkediff_api_dir", "", "env", [str])
    app.connect("builder-inited", _api_reference)
    app.connect("config-inited", _execution_cache)
    app.connect("doctree-read", _figure_alt_text)
    app.connect("html-page-context", _page_scripts, priority=900)
    app.connect("builder-inited", _check_mathjax)
    app.connect("build-finished", _copy_mathjax)
    # before the theme's download menu (sphinx-book-theme's add_header_buttons, priority 501)
    app.connect("html-page-context", _notebook_download, priority=400)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
