"""Numbers in a chapter's prose that are neither computed (glued) nor checked (asserted): the offenders.

    .venv/bin/python benchmarks/prose_numbers.py [book/01_gaussian_measures.md ...]   (default: the theory chapters)

prints every offender as ``file:line: literal  | context`` and exits 1 if there is any. ``--all`` also lists the
glued, asserted and exempt numbers, with a count per chapter.

The rule, applied to a jupytext MyST chapter (```` ```{code-cell} ```` blocks):

1. **Prose** is what a reader reads as text. Dropped before numbers are looked for: the front matter, code cells,
   fenced blocks that are not prose (```` ```{math} ````, ```` ```{bibliography} ````, ```` ```python ```` and
   other literal blocks), directive option lines (``:label: ex-01-1``, ``:class: dropdown``), the argument of a
   directive that is not a title (``{solution} ex-01-1``, ``{figure} path``), display math ``$$...$$`` with its
   ``(eq-label)``, inline math ``$...$``, every role with its content (``{cite}``, ``{doc}``,
   ``{ref}``, ``{prf:ref}``, ``{eq}``, ``{math}``, ``{glue:text}``...), targets ``(label)=``, URLs and link targets,
   HTML comments. Inline code spans stay: an identifier in them is not a number (rule 2), a value typed in them is.
2. A **numeric literal** is a run of digits not glued to a word on its left (``T6``, ``H2``, ``ex-01-1`` and
   ``x_1`` are names, not numbers), with an optional sign, decimals, exponent (``1e-5``, ``2.4e-7``), ``%`` or
   ``/denominator`` (``3/2``), and a thousands separator ``20,000``/``20_000``.
3. **Glued** numbers need nothing: they are ``{glue:...}`` roles, dropped in step 1. Every glued name must be
   glued (``glue("name", ...)``) by a code cell of the same chapter, or it is reported.
4. A literal is **asserted** when a hidden code cell of the chapter (tags ``remove-cell``, ``remove-input``,
   ``hide-input`` or ``hide-cell``) has an ``assert`` statement carrying the comment ``# prose: <snippet>`` on one of
   its lines, and the literal lies inside an occurrence of ``<snippet>`` in the chapter's Markdown (matched word
   for word, any whitespace or line break between words). The snippet names the sentence the assertion checks; a
   marker whose snippet is found nowhere in the Markdown is reported (stale: the sentence changed). A snippet may
   also name a claim made in words ("converges at first order") or inside math; it then covers no literal but
   still documents what the assertion checks.
5. **Structural** numbers are exempt: a number after a structural word (``Exercise 3``, ``Theorem 1``,
   ``Section 2``, ``Chapter 4``, ``Week 2``, ``Thm. 2.4.5``, ``Algorithm 1``, ``conditions 1-3``, ``level 0`` ...;
   lists ``Exercises 1 and 2``; see `STRUCTURAL_WORDS`), an item number of a numbered list (``1.`` at the start of a
   line), an ordinal (``1st``, ``2nd``), an indexing convention (``1-indexed``), a year 1900-2099 in a reference
   (``(1944)``, ``..., 1986)``), a chapter file name (``06_resolution``), and a number hyphen-joined to a word on its
   left (``Matérn-3/2``, ``DDIM-10``), which is part of a name.
6. Anything else exempt is in `ALLOWLIST` below, with its reason: (chapter stem, snippet) pairs, covering the
   literals inside the snippet exactly like an assertion marker does.

**Directions.** The phrases of `DIRECTIONS` ("from above", "from below") state a direction; each occurrence needs
an assertion marker whose snippet contains it, or it is reported like a number.
"""
from __future__ import annotations

import argparse
import ast
import io
import re
import sys
import tokenize
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THEORY = ["01_gaussian_measures", "02_mercer_spectra", "03_ou_modes", "03a_equivalence", "03b_score",
          "04_substitutions", "05_kolmogorov_residual", "05a_girsanov_bound", "06_resolution", "09_problems_theory"]
HIDDEN = {"remove-cell", "remove-input", "hide-input", "hide-cell"}
DIRECTIONS = ("from above", "from below")  # matched with optional emphasis: "from **above**"

# (chapter stem, snippet of its prose, reason). Keep it short: a number the text states as a result belongs in a
# glue role or an assertion, not here.
# Empty: every number of the theory chapters' prose is glued, asserted or structural.
ALLOWLIST: list[tuple[str, str, str]] = []

# directives whose body is not prose
NON_PROSE = {"math", "code", "code-block", "code-cell", "bibliography", "raw", "glue:figure", "glue:math", "mermaid",
             "literalinclude", "csv-table", "toctree", "tableofcontents"}
# directives whose argument is prose (a title); other arguments (labels, paths) are dropped
TITLED = {"admonition", "exercise", "note", "tip", "warning", "important", "seealso", "hint", "attention", "caution",
          "danger", "error", "dropdown", "margin", "sidebar", "topic", "epigraph", "table", "list-table"}
# words after which a number is an index, not a quantity ("level" only with an integer: the chain's noisy levels)
STRUCTURAL_WORDS = (r"exercises?|theorems?|lemmas?|propositions?|corollar(?:y|ies)|definitions?|remarks?|examples?"
                    r"|sections?|chapters?|weeks?|lectures?|figures?|fig\.|tables?|problems?|algorithms?|conditions?"
                    r"|levels?|thm\.|prop\.|eq\.|eqs\.|equations?|appendix|§|ch\.|sec\.|ex\.|pp?\.|vol\.")

NUM_RE = re.compile(
    r"(?<![\w.\\])"                      # not glued to a word or a dot on the left
    r"(?P<sign>[-−+])?"
    r"(?P<body>\d{1,3}(?:[,_]\d{3})+(?!\d)|\d+)"
    r"(?P<dec>\.\d+)?"
    r"(?P<exp>[eE][-−+]?\d+)?"
    r"(?P<frac>/\d+(?:\.\d+)?)?"
    r"(?P<pct>\s?%)?"
    r"(?P<suffix>[A-Za-z_]\w*)?")
ORDINAL_RE = re.compile(r"^(st|nd|rd|th)$")
STRUCT_RE = re.compile(r"(?:\b|^)(?P<word>" + STRUCTURAL_WORDS + r")\s*(?:\d[\d.]*(?:\s*(?:,|and|or|to|-|–)\s*)?)*$",
                       re.IGNORECASE)
MARKER_RE = re.compile(r"#\s*prose:\s*(.+?)\s*$")


@dataclass
class Number:
    line: int
    literal: str
    context: str
    status: str = "offender"  # offender | asserted | allowlisted | structural
    why: str = ""


@dataclass
class CodeCell:
    line: int            # line of the opening fence (1-based)
    tags: list[str]
    source: str


@dataclass
class Chapter:
    path: Path
    text: str
    prose: str                          # the text with everything but prose blanked (same offsets, same newlines)
    markdown: str                       # the text with code cells and front matter blanked (snippets match here)
    cells: list[CodeCell] = field(default_factory=list)
    glue_roles: list[tuple[int, str]] = field(default_factory=list)


def _blank(chars: list[str], start: int, end: int) -> None:
    for i in range(start, end):
        if chars[i] != "\n":
            chars[i] = " "


FENCE_RE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})\s*(?:\{(?P<name>[^}]+)\})?(?P<arg>.*)$")


def parse(text: str, path: Path | None = None) -> Chapter:
    """Split a MyST chapter into prose (with non-prose blanked) and code cells."""
    lines = text.splitlines(keepends=True)
    starts = [0]
    for ln in lines:
        starts.append(starts[-1] + len(ln))
    prose = list(text)
    markdown = list(text)
    cells: list[CodeCell] = []
    i = 0
    if lines and lines[0].strip() == "---":  # front matter
        j = next((k for k in range(1, len(lines)) if lines[k].strip() == "---"), 0)
        _blank(prose, 0, starts[j + 1])
        _blank(markdown, 0, starts[j + 1])
        i = j + 1
    stack: list[str] = []  # open prose fences
    while i < len(lines):
        line = lines[i].rstrip("\n")
        m = FENCE_RE.match(line)
        if m and stack and line.strip() == stack[-1]:  # closes the innermost prose directive
            stack.pop()
            _blank(prose, starts[i], starts[i + 1])
            i += 1
            continue
        if not m:
            i += 1
            continue
        fence, name, arg = m["fence"], (m["name"] or "").strip(), m["arg"]
        # options: ":key: value" lines, or a "---" yaml block
        j = i + 1
        opts: list[str] = []
        if j < len(lines) and lines[j].strip() == "---":
            k = next((k for k in range(j + 1, len(lines)) if lines[k].strip() == "---"), j)
            opts = lines[j + 1:k]
            j = k + 1
        else:
            while j < len(lines) and re.match(r"^\s*:[\w-]+:", lines[j]):
                opts.append(lines[j])
                j += 1
        if name == "code-cell" or name in NON_PROSE or not name:  # a literal block: find its closing fence
            k = next((k for k in range(j, len(lines)) if lines[k].strip() == fence), len(lines) - 1)
            _blank(prose, starts[i], starts[k + 1])
            if name == "code-cell":
                _blank(markdown, starts[i], starts[k + 1])
                tags = []
                for o in opts:
                    t = re.match(r"^\s*:?tags:?\s*\[(.*)\]", o)
                    if t:
                        tags += [x.strip().strip("'\"") for x in t[1].split(",") if x.strip()]
                cells.append(CodeCell(i + 1, tags, "".join(lines[j:k])))
            i = k + 1
            continue
        # a prose directive: blank the fence, the name, a non-title argument and the options
        a0 = starts[i] + len(line) - len(arg)
        _blank(prose, starts[i], a0)
        if name not in TITLED and not name.startswith("prf:"):
            _blank(prose, a0, starts[i] + len(line))
        _blank(prose, starts[i + 1], starts[j])
        stack.append(fence)
        i = j
    s = "".join(prose)
    ch = Chapter(path or Path("<string>"), text, s, "".join(markdown), cells)
    ch.prose = _blank_inline(ch, s)
    return ch


INLINE = [
    ("comment", re.compile(r"<!--.*?-->", re.S)),
    ("dmath", re.compile(r"\$\$.+?\$\$(?:[ \t]*\([\w:-]+\))?", re.S)),
    ("role", re.compile(r"\{(?P<role>[\w:.+-]+)\}`(?P<content>[^`]*)`")),
    ("imath", re.compile(r"(?<![\\$])\$(?!\$)(?:[^$\n]|\n(?!\s*\n))+?(?<!\\)\$")),
    ("target", re.compile(r"^\s*\([\w:.-]+\)=\s*$", re.M)),
    ("url", re.compile(r"https?://[^\s)>\]]+")),
    ("link", re.compile(r"\]\([^)\s]*\)")),
]


def _blank_inline(ch: Chapter, s: str) -> str:
    chars = list(s)
    for kind, rx in INLINE:
        cur = "".join(chars)
        for m in rx.finditer(cur):
            if kind == "role" and m["role"].startswith("glue"):
                ch.glue_roles.append((cur.count("\n", 0, m.start()) + 1, m["content"].split(":")[0].strip()))
            _blank(chars, m.start(), m.end())
    return "".join(chars)


def glued_in(code: str, name: str) -> bool:
    """Whether the chapter's code glues `name`: ``glue("name", ...)``, an f-string ``glue(f"{x}_status", ...)``
    whose pattern matches it, or ``glue(variable, ...)`` with "name" a string literal of the code."""
    for f, _, first in re.findall(r"glue\(\s*(f?)([\"'])(.*?)\2", code):
        if first == name or (f and re.fullmatch(re.sub(r"\\\{.*?\\\}", r"\\w+", re.escape(first)), name)):
            return True
    return bool(re.search(r"glue\(\s*[A-Za-z_]\w*\s*,", code)
                and re.search(r"[\"']" + re.escape(name) + r"[\"']", code))


def snippet_spans(markdown: str, snippet: str) -> list[tuple[int, int]]:
    """Where a snippet occurs in the chapter's Markdown, word for word, any whitespace between words."""
    words = snippet.split()
    if not words:
        return []
    rx = re.compile(r"\s+".join(re.escape(w) for w in words))
    return [(m.start(), m.end()) for m in rx.finditer(markdown)]


def markers(cell: CodeCell) -> list[str]:
    """The ``# prose: <snippet>`` comments of a cell that sit on the lines of an assert statement."""
    try:
        tree = ast.parse(cell.source)
    except SyntaxError:
        return []
    assert_lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Assert):
            assert_lines.update(range(node.lineno, (node.end_lineno or node.lineno) + 1))
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(cell.source).readline):
        if tok.type == tokenize.COMMENT and tok.start[0] in assert_lines:
            m = MARKER_RE.search(tok.string)
            if m:
                out.append(m[1])
    return out


def _structural(prose: str, m: re.Match, line_start: int) -> str:
    """Why a literal is structural, or ''."""
    before = prose[max(0, m.start() - 60):m.start()].replace("\n", " ")
    suffix = m["suffix"] or ""
    if ORDINAL_RE.match(suffix):
        return "ordinal"
    if suffix.startswith("_"):
        return "file name"
    if re.match(r"-(indexed|based)\b", prose[m.end():m.end() + 9]):
        return "indexing convention"
    sm = STRUCT_RE.search(before.rstrip() + " ") or STRUCT_RE.search(before)
    plain_integer = not (m["sign"] or m["dec"] or m["exp"] or m["frac"] or m["pct"])
    if sm and (plain_integer or not sm["word"].lower().startswith("level")):
        return "structural reference"
    body = m["body"]
    if (len(body) == 4 and 1900 <= int(body) <= 2099 and not (m["dec"] or m["exp"] or m["frac"] or m["pct"])
            and (prose[m.start() - 1:m.start()] in ("(", " ") and prose[m.end():m.end() + 1] in (")", ";", ","))):
        return "year"
    left = prose[max(0, m.start() - 1):m.start()]
    if left == "-" and m.start() >= 2 and re.match(r"[^\W\d_]", prose[m.start() - 2]) and not m["sign"]:
        return "name"
    if re.match(r"^[ \t]*$", prose[line_start:m.start()]) and re.match(r"[.)][ \t]", prose[m.end():m.end() + 2]):
        return "list enumerator"
    return ""


def check(ch: Chapter, stem: str | None = None) -> tuple[list[Number], list[str]]:
    """Every numeric literal of the prose with its status, and the problems that are not numbers (stale markers,
    glue roles without a glue call)."""
    stem = stem or ch.path.stem
    problems: list[str] = []
    covered: list[tuple[int, int, str]] = []
    for cell in ch.cells:
        if not HIDDEN & set(cell.tags):
            continue
        for snip in markers(cell):
            spans = snippet_spans(ch.markdown, snip)
            if not spans:
                problems.append(f"{ch.path.name}:{cell.line}: stale marker, not in the prose: # prose: {snip}")
            covered += [(a, b, "asserted") for a, b in spans]
    for st, snip, _reason in ALLOWLIST:
        if st != stem:
            continue
        spans = snippet_spans(ch.markdown, snip)
        if not spans:
            problems.append(f"{ch.path.name}: stale allowlist entry: {snip}")
        covered += [(a, b, "allowlisted") for a, b in spans]
    code = "\n".join(c.source for c in ch.cells)
    for line, name in ch.glue_roles:
        if not glued_in(code, name):
            problems.append(f"{ch.path.name}:{line}: glue role {name!r} has no glue() call in the chapter")
    numbers: list[Number] = []
    prose = ch.prose
    for m in NUM_RE.finditer(prose):
        suffix = m["suffix"] or ""
        line = prose.count("\n", 0, m.start()) + 1
        ls = prose.rfind("\n", 0, m.start()) + 1
        le = prose.find("\n", m.end())
        context = ch.text[ls:le if le >= 0 else None].strip()
        lit = m.group(0)[: len(m.group(0)) - len(suffix)] if suffix and not ORDINAL_RE.match(suffix) else m.group(0)
        n = Number(line, lit.strip(), context)
        cov = next((c for c in covered if c[0] <= m.start() and m.end() - len(suffix) <= c[1]), None)
        why = _structural(prose, m, ls)
        if why:
            n.status, n.why = "structural", why
        elif cov:
            n.status = cov[2]
        numbers.append(n)
    for phrase in DIRECTIONS:
        for m in re.finditer(r"\s+".join(r"[*_]*" + re.escape(w) + r"[*_]*" for w in phrase.split()), prose):
            line = prose.count("\n", 0, m.start()) + 1
            cov = next((c for c in covered if c[0] <= m.start() and m.end() <= c[1] and c[2] == "asserted"), None)
            numbers.append(Number(line, phrase, ch.text.splitlines()[line - 1].strip(),
                                  "asserted" if cov else "offender", "direction"))
    return numbers, problems


def offenders(path: Path) -> list[str]:
    """Offending numbers and problems of one chapter file, as printable lines (empty: the chapter passes)."""
    ch = parse(path.read_text(), path)
    numbers, problems = check(ch)
    return [f"{path.name}:{n.line}: {n.literal}  | {n.context}" for n in numbers if n.status == "offender"] + problems


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--all", action="store_true", help="list every number with its status, and counts per chapter")
    args = ap.parse_args(argv)
    files = args.files or [ROOT / "book" / f"{s}.md" for s in THEORY]
    bad = 0
    for f in files:
        ch = parse(f.read_text(), f)
        numbers, problems = check(ch)
        if args.all:
            counts = {k: 0 for k in ("asserted", "allowlisted", "structural", "offender")}
            for n in numbers:
                counts[n.status] += 1
                print(f"  {n.status:12s} {f.name}:{n.line}: {n.literal} {('(' + n.why + ')') if n.why else ''}")
            print(f"{f.name}: {len(ch.glue_roles)} glued, " + ", ".join(f"{v} {k}" for k, v in counts.items()))
        for n in numbers:
            if n.status == "offender":
                print(f"{f.name}:{n.line}: {n.literal}  | {n.context}")
                bad += 1
        for p in problems:
            print(p)
            bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
