"""The applied chapters read as a course: at most 30% visible code, every exercise with its solution in the
sphinx-exercise form, learning goals at the top and a summary at the end."""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("visible_code_share", ROOT / "benchmarks" / "visible_code_share.py")
vcs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(vcs)

CHAPTERS = ["01_gaussian_measures", "02_mercer_spectra", "03_ou_modes", "03a_equivalence", "03b_score",
            "04_substitutions", "05_kolmogorov_residual", "05a_girsanov_bound", "06_resolution",
            "10_pusht_benchmark", "11_pusht_training", "12_pusht_residual", "13_pusht_cm_failure", "14_pusht_vision",
            "20_conwip_line", "22_bottleneck_detection", "23_hj_dispatch"]
PROBLEM_SETS = ["19_problems_pusht", "29_problems_manufacturing"]


@pytest.mark.parametrize("stem", CHAPTERS)
def test_visible_code_at_most_30_percent(stem):
    assert vcs.share(ROOT / "book" / f"{stem}.md")["share"] <= 0.30


@pytest.mark.parametrize("stem", CHAPTERS + PROBLEM_SETS)
def test_every_exercise_has_a_solution(stem):
    text = (ROOT / "book" / f"{stem}.md").read_text()
    labels = re.findall(r"```\{exercise\}[^\n]*\n:label: (ex-[\w-]+)", text)
    solutions = re.findall(r"```\{solution\} (ex-[\w-]+)\n:class: dropdown", text)
    assert labels and sorted(labels) == sorted(solutions), (labels, solutions)
    assert "{admonition} Solution" not in text and "{admonition} Exercise" not in text
    assert "Learning goals" in text
    if stem in CHAPTERS:
        assert "\n## Summary\n" in text
