"""The theory chapters' form: results and equations labelled and referred to by role, exercises numbered (the
sphinx-exercise form, a dropdown solution each), at most 30% visible code."""
from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


pn, vcs = _load("prose_numbers"), _load("visible_code_share")
THEORY = pn.THEORY


def text(stem: str) -> str:
    return (ROOT / "book" / f"{stem}.md").read_text()


def prf_labels(stem: str) -> list[str]:
    return re.findall(r"```\{prf:(?!proof)[\w-]+\}[^\n]*\n:label: ([\w-]+)", text(stem))


def eq_labels(stem: str) -> list[str]:
    t = text(stem)
    return re.findall(r"\$\$[ \t]*\(([\w:-]+)\)", t) + re.findall(r"```\{math\}[^\n]*\n:label: ([\w:-]+)", t)


@pytest.mark.parametrize("stem", THEORY)
def test_every_result_box_has_a_label(stem):
    boxes = re.findall(r"```\{prf:(?!proof)[\w-]+\}[^\n]*\n(?::label: [\w-]+)?", text(stem))
    assert all(":label: " in b for b in boxes), [b for b in boxes if ":label: " not in b]


@pytest.mark.parametrize("stem", THEORY)
def test_every_exercise_is_numbered_with_a_dropdown_solution(stem):
    t = text(stem)
    labels = re.findall(r"```\{exercise\}[^\n]*\n:label: (ex-[\w-]+)", t)
    solutions = re.findall(r"```\{solution\} (ex-[\w-]+)\n:class: dropdown", t)
    assert labels and sorted(labels) == sorted(solutions), (labels, solutions)
    assert t.count("```{exercise}") == len(labels) and t.count("```{solution}") == len(solutions)
    assert not re.search(r"\{admonition\}\s*(Exercise|Solution|Problem)", t)


@pytest.mark.parametrize("stem", THEORY)
def test_visible_code_at_most_30_percent(stem):
    assert vcs.share(ROOT / "book" / f"{stem}.md")["share"] <= 0.30


@pytest.mark.parametrize("stem", THEORY)
def test_references_are_roles_not_typed_numbers(stem):
    """Exercises, results and equations of the book are referred to by {ref}, {prf:ref} and {eq}; a typed
    "Exercise 2" or "(3)" is not. ("Theorem 1" is the paper's theorem, claim T7, not a box of the book.)"""
    ch = pn.parse(text(stem), Path(f"{stem}.md"))
    prose = re.sub(r"^#+ .*$", "", ch.prose, flags=re.M)  # headings ("## Problem 1: ...") name, they do not refer
    typed = re.findall(r"\b(?:Exercises?|Problems?|Propositions?|Definitions?|Lemmas?|Corollar(?:y|ies)|Eqs?\.|"
                       r"[Ee]quations?) \(?\d+\)?|\bTheorem (?!1\b)\d+|\bthe (?:equation|formula|display) "
                       r"(?:above|below)\b", prose)
    assert typed == []


@pytest.mark.parametrize("stem", THEORY)
def test_roles_resolve(stem):
    t = text(stem)
    assert set(re.findall(r"\{eq\}`([\w:-]+)`", t)) <= set(eq_labels(stem))
    all_prf = {label for s in THEORY for label in prf_labels(s)}
    assert set(re.findall(r"\{prf:ref\}`([\w-]+)`", t)) <= all_prf
    all_ex = {label for s in (p.stem for p in (ROOT / "book").glob("*.md"))
              for label in re.findall(r":label: (ex-[\w-]+)", text(s))}
    assert {r for r in re.findall(r"\{ref\}`([\w-]+)`", t) if r.startswith("ex-")} <= all_ex


def test_labels_are_unique_across_the_theory_chapters():
    labels = [label for s in THEORY for label in prf_labels(s) + eq_labels(s)
              + re.findall(r":label: (ex-[\w-]+)", text(s))]
    assert len(labels) == len(set(labels))
