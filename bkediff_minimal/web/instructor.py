"""The instructor build: the graded problem sets' solutions only where a lecturer grades them.

The book's configuration names the graded problem sets once (``graded_problem_sets`` under ``sphinx: config:`` in
``_config.yml``, a list of docnames). The chapters themselves carry no build logic: their solutions are written as
usual, as sphinx-exercise ``{solution}`` directives or as admonitions titled "Solution".

* **The student book** (``make book``, any build without the switch below): in a graded problem set every solution,
  with the code cells that directly follow it (a problem's computational solution: the cells after the solution,
  before the next text), is replaced by a one-line note that it is in the instructor build. The page's
  downloads lose them too: the ``.md`` copied to ``_sources/`` and the ``.ipynb`` of the download menu are written
  from the source with the same blocks removed. The search index is built from the pages, so it has none of them.
  Every other chapter keeps its exercises' dropdown solutions.
* **The instructor build** (``make instructor-book``: ``BKEDIFF_INSTRUCTOR=1``, since ``jupyter-book build`` passes
  no Sphinx tags; with ``sphinx-build``, ``-t instructor`` does the same): every solution stays, and each graded
  problem set opens with a banner saying that this build contains the solutions. The switch also sets the Sphinx
  tag ``instructor`` (for an ``{only} instructor`` block) and the config value ``instructor_build``, which is part
  of the environment, so one doctree folder never mixes the two builds.

A graded problem set that is not a page of the book, or has no solution to withhold, is a warning (an error in the
strict build): a renamed chapter or a solution written in another form would otherwise be published silently.
"""
from __future__ import annotations

import os
import re

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.transforms import SphinxTransform
from sphinx.util import logging

logger = logging.getLogger(__name__)

ENV_VAR = "BKEDIFF_INSTRUCTOR"
TAG = "instructor"
NOTE = "Solution: in the instructor build of this book (make instructor-book), for grading."
BANNER = ("This page shows the solutions of a graded problem set. The student book (make book) shows each problem "
          "without its solution: publish that one to students.")


def _switched_on(value: str | None) -> bool:
    return (value or "").strip().lower() in ("1", "true", "yes", "on")


def _config_inited(app: Sphinx, config) -> None:
    on = bool(config.instructor_build) or app.tags.has(TAG) or _switched_on(os.environ.get(ENV_VAR))
    config.instructor_build = on
    if on:
        app.tags.add(TAG)
        logger.info("[bkediff] instructor build: the graded problem sets keep their solutions")


def is_graded(app: Sphinx, docname: str) -> bool:
    return docname in set(app.config.graded_problem_sets or ())


def withholds(app: Sphinx, docname: str) -> bool:
    """Whether this build removes `docname`'s solutions (a graded problem set in the student build)."""
    return is_graded(app, docname) and not app.config.instructor_build


# ---------------------------------------------------------------------------------------------- in the doctree
def _is_solution(node: nodes.Node) -> bool:
    try:
        from sphinx_exercise.nodes import solution_node
    except ImportError:  # pragma: no cover - sphinx-exercise is a requirement of the book
        solution_node = ()
    if solution_node and isinstance(node, solution_node):
        return True
    return (isinstance(node, nodes.admonition) and len(node.children) > 0 and isinstance(node[0], nodes.title)
            and node[0].astext().strip().lower().startswith("solution"))


def _solutions(document: nodes.document) -> list[nodes.Element]:
    """The outermost solutions of a page, in order."""
    found = [n for n in document.findall(_is_solution)]
    return [n for n in found if not any(_inside(n, other) for other in found if other is not n)]


def _inside(node: nodes.Node, other: nodes.Node) -> bool:
    parent = node.parent
    while parent is not None:
        if parent is other:
            return True
        parent = parent.parent
    return False


def _code_cells_after(node: nodes.Element) -> list[nodes.Element]:
    """The notebook code cells that directly follow `node` (a problem's computational solution)."""
    parent, cells = node.parent, []
    for sibling in parent.children[parent.index(node) + 1:]:
        if isinstance(sibling, nodes.container) and sibling.get("nb_element") == "cell_code":
            cells.append(sibling)
        elif isinstance(sibling, (nodes.comment, nodes.target)):
            continue
        else:
            break
    return cells


def _forget(transform: SphinxTransform, removed: list[nodes.Element]) -> None:
    """Drop the ids, names and registry entries of removed nodes, so no reference resolves into them (one that
    tries is then a missing-reference warning, as it should be: it points at a withheld solution)."""
    document, env = transform.document, transform.env
    ids, registry = set(), getattr(env, "sphinx_exercise_registry", {})
    for node in removed:
        for el in node.findall(nodes.Element):
            ids.update(el.get("ids", []))
            for name in el.get("names", []):
                document.nameids.pop(name, None)
                document.nametypes.pop(name, None)
            if isinstance(el, nodes.math_block) and el.get("label"):
                env.get_domain("math").data.get("objects", {}).pop(el["label"], None)
    for i in ids:
        document.ids.pop(i, None)
    for label in [k for k, v in registry.items() if v.get("docname") == env.docname and k in ids]:
        del registry[label]
    cite = env.domains.get("cite")  # sphinxcontrib-bibtex notes a citation when it parses it: the page's
    if cite is not None and "citation_refs" in cite.data:  # bibliography would list what only a solution cites
        cite.data["citation_refs"] = [r for r in cite.data["citation_refs"]
                                      if not (r.docname == env.docname and r.citation_ref_id in ids)]


class GradedSolutions(SphinxTransform):
    """In a graded problem set: the student build replaces each solution (and the code cells right after it) by
    a note; the instructor build adds a banner. Runs before Sphinx's domains collect the page's labels (850)."""

    default_priority = 845

    def apply(self, **kwargs) -> None:
        app, docname = self.app, self.env.docname
        if not is_graded(app, docname):
            return
        solutions = _solutions(self.document)
        self.env.bkediff_graded_solutions = getattr(self.env, "bkediff_graded_solutions", {})
        self.env.bkediff_graded_solutions[docname] = len(solutions)
        if app.config.instructor_build:
            section = next(iter(self.document.findall(nodes.section)), None)
            if section is not None:
                banner = nodes.admonition("", nodes.title("", "Instructor build"),
                                          nodes.paragraph("", BANNER), classes=["warning", "bkediff-instructor"])
                section.insert(1 if section.children and isinstance(section[0], nodes.title) else 0, banner)
            return
        removed = []
        for solution in solutions:
            cells = _code_cells_after(solution)
            note = nodes.paragraph("", "", nodes.emphasis("", NOTE), classes=["bkediff-solution-withheld"])
            solution.replace_self(note)
            for cell in cells:
                cell.parent.remove(cell)
            removed += [solution, *cells]
        _forget(self, removed)


def _purge(app: Sphinx, env, docname: str) -> None:
    getattr(env, "bkediff_graded_solutions", {}).pop(docname, None)


def _merge(app: Sphinx, env, docnames, other) -> None:
    env.bkediff_graded_solutions = {**getattr(env, "bkediff_graded_solutions", {}),
                                    **{d: n for d, n in getattr(other, "bkediff_graded_solutions", {}).items()
                                       if d in docnames}}


def _check(app: Sphinx, env) -> None:
    counts = getattr(env, "bkediff_graded_solutions", {})
    for docname in app.config.graded_problem_sets or ():
        if docname not in env.found_docs:
            logger.warning(f"graded_problem_sets names {docname!r}, which is not a page of the book")
        elif counts.get(docname, 0) == 0:
            logger.warning(f"graded problem set {docname!r} has no solution to withhold (a {{solution}} or an "
                           "admonition titled 'Solution')", location=docname)


# ------------------------------------------------------------------------------------------------- in the source
_OPEN = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|:{3,})\{(?P<name>solution|admonition)\}(?P<arg>[^\n]*)$")
_CODE_CELL = re.compile(r"^(?P<fence>`{3,})\{code-cell\}")


def _block_end(lines: list[str], start: int, indent: str, fence: str) -> int:
    """Index of the line after the block opened at `start` (its closing fence: the same character, at least as
    long, alone on a line at the same indent)."""
    close = re.compile(rf"^{re.escape(indent)}{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$")
    for i in range(start + 1, len(lines)):
        if close.match(lines[i]):
            return i + 1
    return len(lines)


def withhold_in_source(text: str) -> tuple[str, int]:
    """A MyST page's source with its solutions replaced by the note, and the code cells right after each removed
    (what the student build does to the page); returns the text and the number of solutions removed."""
    lines, out, i, n = text.split("\n"), [], 0, 0
    while i < len(lines):
        m = _OPEN.match(lines[i])
        if not m or (m["name"] == "admonition" and not m["arg"].strip().lower().startswith("solution")):
            out.append(lines[i])
            i += 1
            continue
        n += 1
        i = _block_end(lines, i, m["indent"], m["fence"])
        out.append(f"{m['indent']}*{NOTE}*")
        while True:  # the code cells that follow, blank lines between
            j = i
            while j < len(lines) and not lines[j].strip():
                j += 1
            c = _CODE_CELL.match(lines[j]) if j < len(lines) else None
            if not c:
                break
            i = _block_end(lines, j, "", c["fence"])
    return "\n".join(out), n


def student_source(app: Sphinx, docname: str, text: str) -> str:
    """`text` (the source of `docname`) as this build publishes it."""
    return withhold_in_source(text)[0] if withholds(app, docname) else text


def _strip_copied_sources(app: Sphinx, exception: Exception | None) -> None:
    """The student build's ``_sources/`` copy of a graded problem set, without its solutions (Sphinx copies the
    source as it is after writing the page)."""
    if exception is not None or app.builder.format != "html" or app.config.instructor_build:
        return
    from pathlib import Path

    for docname in app.config.graded_problem_sets or ():
        if docname not in app.env.found_docs:
            continue
        suffix = app.env.doc2path(docname, False)[len(docname):]
        name = docname + suffix
        if suffix != app.config.html_sourcelink_suffix:
            name += app.config.html_sourcelink_suffix
        copy = Path(app.outdir) / "_sources" / name
        if copy.is_file():
            text = Path(app.env.doc2path(docname)).read_text(encoding="utf-8")
            copy.write_text(student_source(app, docname, text), encoding="utf-8")


def setup(app: Sphinx) -> None:
    app.add_config_value("graded_problem_sets", [], "env", [list, tuple])
    app.add_config_value("instructor_build", False, "env", [bool])
    app.connect("config-inited", _config_inited)
    app.add_transform(GradedSolutions)
    app.connect("env-purge-doc", _purge)
    app.connect("env-merge-info", _merge)
    app.connect("env-check-consistency", _check)
    app.connect("build-finished", _strip_copied_sources)
