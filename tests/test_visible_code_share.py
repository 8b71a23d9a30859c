"""benchmarks/visible_code_share.py counts the code a reader sees: folded or removed cells do not count."""
import importlib.util
from pathlib import Path

from myst_text import FRONT_MATTER

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("visible_code_share", ROOT / "benchmarks" / "visible_code_share.py")
vcs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(vcs)

CHAPTER = FRONT_MATTER + """
# A chapter

Two lines
of text.

```{code-cell} ipython3
x = 1

y = 2
```

```{code-cell} ipython3
:tags: [hide-input]
import numpy
```

```{code-cell} ipython3
:tags: [remove-cell]
assert x == 1
assert y == 2
```
"""


def test_share_counts_visible_code_over_non_blank_lines(tmp_path):
    path = tmp_path / "ch.md"
    path.write_text(CHAPTER)
    r = vcs.share(path)
    assert (r["visible_code"], r["folded_code"]) == (2, 3)
    assert r["markdown"] == 3 and r["total"] == 8 and r["share"] == 2 / 8


def test_theory_part_is_read_from_the_toc():
    stems = vcs.theory_stems()
    assert stems[0] == "01_gaussian_measures" and "05_kolmogorov_residual" in stems
