"""benchmarks/prose_numbers.py: every number a theory chapter's text states is glued or asserted. The parser on small
chapters, then every theory chapter (statically: no notebook is executed)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from myst_text import FRONT_MATTER

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("prose_numbers", ROOT / "benchmarks" / "prose_numbers.py")
pn = importlib.util.module_from_spec(spec)
sys.modules["prose_numbers"] = pn  # its dataclasses look their module up while the module runs
spec.loader.exec_module(pn)

FRONT = FRONT_MATTER + "\n# A chapter\n\n"


def cell(source: str, tags: str = "") -> str:
    return "```{code-cell} ipython3\n" + (f":tags: [{tags}]\n" if tags else "") + source.strip("\n") + "\n```\n"


def numbers(markdown: str, stem: str = "x") -> tuple[list, list[str]]:
    return pn.check(pn.parse(FRONT + markdown, Path(f"{stem}.md")), stem)


def offenders(markdown: str) -> list[str]:
    nums, problems = numbers(markdown)
    return [n.literal for n in nums if n.status == "offender"] + problems


def test_a_typed_number_is_found_with_its_line():
    nums, problems = numbers("Some text.\n\nThe fitted slope is 4.1 on the finest grid.\n")
    bad = [n for n in nums if n.status == "offender"]
    assert [n.literal for n in bad] == ["4.1"] and not problems
    assert bad[0].line == FRONT.count("\n") + 3 and "fitted slope" in bad[0].context


@pytest.mark.parametrize("literal", ["2.4e-7", "1e-5", "3/2", "95%", "20,000", "-4", "0.999"])
def test_numeric_literals_are_read_whole(literal):
    assert offenders(f"A value of {literal} here.\n") == [literal]


def test_a_glued_number_passes_and_an_unglued_role_is_reported():
    glued = cell('from myst_nb import glue\nglue("slope", -4.08, display=False)', "remove-cell")
    assert offenders(glued + "\nThe slope is {glue:text}`slope:.2f`.\n") == []
    problems = offenders(glued + "\nThe slope is {glue:text}`slope:.2f`, the rank {glue:text}`rank:.1f`.\n")
    assert len(problems) == 1 and "'rank'" in problems[0]
    looped = cell('for name, v in (("r_nys", 2.7), ("r_gram", 2.9)):\n    glue(name, v, display=False)')
    templated = cell('for c in ("t1", "t2"):\n    glue(f"{c}_status", c, display=False)')
    assert offenders(looped + templated + "\n{glue:text}`r_gram:.1f` and {glue:text}`t2_status`.\n") == []


def test_numbers_in_math_code_and_roles_are_ignored():
    text = ("Inline $k^{-4}$ and $\\ell = 0.3$, display\n\n$$\nx = 3 + 2\n$$ (eq-1)\n\n"
            "```{math}\n:label: eq-2\ny = 5\n```\n\n"
            "A role {math}`z = 7`, a citation {cite}`ch01-cameron1944transformations`, {doc}`06_resolution`, "
            "{ref}`ex-01-1`, {prf:ref}`thm-1`, {eq}`eq-1`, a link [text](https://example.org/page/42) and "
            "https://example.org/99.\n\n(sec-2)=\n## A section\n\n" + cell("x = 12345\nprint(6789)"))
    assert offenders(text) == []


def test_directive_options_and_label_arguments_are_ignored_titles_are_prose():
    text = ("```{exercise} a title\n:label: ex-01-1\nThe statement.\n```\n\n"
            "```{solution} ex-01-1\n:class: dropdown\n\nThe answer.\n```\n\n"
            "```{figure} fig_2.png\n:width: 80%\n\nA caption.\n```\n")
    assert offenders(text) == []
    assert offenders("```{exercise} a title with 12 in it\n:label: ex-01-1\nText.\n```\n") == ["12"]


def test_an_asserted_number_passes():
    prose = "The fitted slope is 4.1 on the finest grid.\n\n"
    check = cell("slope = 4.08\nassert round(slope, 1) == 4.1  # prose: slope is 4.1 on the", "remove-cell")
    assert offenders(prose + check) == []
    # a multi-line assert carries its marker on any of its lines; the snippet may span a line break of the prose
    check = cell("slope = 4.08\nassert (round(slope, 1)\n        == 4.1)  # prose: fitted slope is 4.1 on",
                 "remove-cell")
    assert offenders("The fitted\nslope is 4.1 on the grid.\n\n" + check) == []


@pytest.mark.parametrize("source, tags", [
    ("assert True  # prose: slope is 4.1", ""),                          # a visible cell does not count
    ("x = 1  # prose: slope is 4.1\nassert x == 1", "remove-cell"),     # the marker is not on an assert
    ("assert True  # prose: slope is 4.2", "remove-cell"),               # another sentence (and a stale marker)
])
def test_a_marker_counts_only_on_an_assert_of_a_hidden_cell_naming_the_sentence(source, tags):
    assert "4.1" in offenders("The slope is 4.1 here.\n\n" + cell(source, tags))


def test_a_stale_marker_is_reported():
    problems = numbers("No numbers.\n\n" + cell("assert True  # prose: a sentence that was rewritten",
                                                "remove-cell"))[1]
    assert len(problems) == 1 and "stale marker" in problems[0]


@pytest.mark.parametrize("text", [
    "As in Exercise 3 and Theorem 1.", "See Section 2.3, Chapter 4 and Thm. 2.4.5 of the book.",
    "Exercises 1 and 2, conditions 1-3.", "Cameron and Martin (1944) and (Time reversal of diffusions, 1986).",
    "The Matérn-3/2 kernel and DDIM-10.", "The 1st and 2nd modes.", "See 06_resolution.",
    "The paper's Algorithm 1 at the noisy level 0, in 1-indexed levels.", "1. a numbered\n2. list",
])
def test_structural_numbers_are_exempt(text):
    nums, _ = numbers(text + "\n")
    assert nums and all(n.status == "structural" for n in nums), [(n.literal, n.status) for n in nums]


def test_a_decimal_after_level_is_a_quantity():
    assert offenders("At the noise level 0.3 the loss is flat.\n") == ["0.3"]


def test_directions_need_an_assertion():
    text = "The exponents approach 3 from **above**.\n\n"
    nums, _ = numbers(text)
    assert sorted(n.literal for n in nums if n.status == "offender") == ["3", "from above"]
    check = cell("e = 3.03\nassert e > 3  # prose: approach 3 from **above**", "remove-cell")
    assert offenders(text + check) == []


def test_the_allowlist_covers_its_snippet(monkeypatch):
    monkeypatch.setattr(pn, "ALLOWLIST", [("x", "we take nu = 3/2 here", "an input of the text")])
    nums, problems = numbers("As a definition we take nu = 3/2 here.\n")
    assert [n.status for n in nums] == ["allowlisted"] and not problems


def test_the_command_line_exits_1_on_an_offender(tmp_path, capsys):
    bad = tmp_path / "bad.md"
    bad.write_text(FRONT + "The slope is 4.1.\n")
    assert pn.main([str(bad)]) == 1 and "bad.md:" in capsys.readouterr().out
    good = tmp_path / "good.md"
    good.write_text(FRONT + "The slope is $4.1$.\n")
    assert pn.main([str(good)]) == 0


@pytest.mark.parametrize("stem", pn.THEORY)
def test_theory_chapter_states_no_unchecked_number(stem):
    """Every number of the chapter's prose is glued, asserted by a hidden cell, or structural."""
    assert pn.offenders(ROOT / "book" / f"{stem}.md") == []


def test_the_theory_chapters_are_the_toc_theory_part():
    spec_v = importlib.util.spec_from_file_location("visible_code_share", ROOT / "benchmarks" / "visible_code_share.py")
    vcs = importlib.util.module_from_spec(spec_v)
    spec_v.loader.exec_module(vcs)
    assert vcs.theory_stems() == pn.THEORY
