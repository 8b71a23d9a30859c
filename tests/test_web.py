"""The book's web pieces that need no browser: the report table's HTML and the figure alt text read from a cell."""
from __future__ import annotations

from html.parser import HTMLParser

from bkediff_minimal import report
from bkediff_minimal.web import report_table, sphinx_book


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.text = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)


def _row(**kw):
    row = {"id": "T1", "claim": "decay <k^-3>", "paper": "exponent -3", "measured": "slope -4.15",
           "run": "ci (live), seeds 0", "status": "not reproduced", "note": "Weyl's law & the fit", "chapter": "02_x"}
    row.update(kw)
    return row


def test_status_badge():
    assert report_table.status_parts("partly (stale: source changed)") == ("partly", "stale: source changed")
    badge = report_table.status_badge("not reproduced (stale: source changed)")
    assert 'class="claim-status claim-status-not-reproduced"' in badge and "claim-stale" in badge
    assert "claim-stale" not in report_table.status_badge("reproduced")
    assert "claim-status-ill-defined-in-the-paper" in report_table.status_badge("ill-defined in the paper")


def test_report_table_html():
    rows = [_row(), _row(id="P1", status="reproduced", note="")]
    out = report_table.render_html(rows, sections={"T1": "Theory", "P1": "PushT"})
    p = _Collect()
    p.feed(out)
    tags = [t for t, _ in p.tags]
    assert tags.count("table") == 1 and tags.count("details") == 2
    heads = [a.get("id") for t, a in p.tags if t == "tr"]
    assert "claim-T1" in heads and "claim-P1" in heads
    text = "".join(p.text)
    assert "decay <k^-3>" in text and "Weyl's law & the fit" in text  # escaped in the HTML, intact as text
    assert "<k^-3>" not in out
    assert "Theory" in text and "PushT" in text
    assert ("a", {"href": "02_x.html"}) in p.tags


def test_report_table_of_the_claims():
    rows = report.claims_table()
    out = report_table.render_html(rows, sections={c.id: c.section for c in report.load_claims()})
    assert out.count('<tr id="claim-') == len(rows) == len(report.load_claims())


def test_figure_text_from_cell_source():
    src = '''fig, axes = plt.subplots(1, 2)
axes[0].set_title("Sample paths"); axes[0].set_xlabel("t")
axes[1].plot(x, y, label="not alt text")
axes[1].set_ylabel(f"norm at t_p = {n}")
fig.suptitle(r"Two panels ($\\ell = 0.3$)")
'''
    assert sphinx_book.figure_text(src) == ["Sample paths", "t", "norm at t_p = ...", "Two panels (\\ell = 0.3)"]
    assert sphinx_book.figure_text("x = 1") == []
    assert sphinx_book.figure_text("%matplotlib inline") == []


def test_figure_text_from_project_plot_functions():
    code = ["from bkediff_minimal.pusht import plots\nimport numpy as np",
            "def show(rows):\n    plt.title('switched samplers')\n    return rows"]
    imports, local = sphinx_book._imports(code), sphinx_book.local_functions(code)
    text = sphinx_book.figure_text("plots.training_curves(study)\nshow(r)\nnp.mean(x)", imports, local)
    assert text[0].startswith("Three panels per epoch")  # the docstring's first paragraph
    assert text[1:] == ["switched samplers"]  # numpy's docstrings are not figure text
