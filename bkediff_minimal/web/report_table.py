"""The report chapter's claims table as compact HTML: id, claim, paper, measured and a colored status badge per claim,
grouped by part, with the run, seeds, full status and note folded into a ``<details>`` under the claim.

It renders the rows of `bkediff_minimal.report.claims_table` as they are (it decides nothing); the badge styles are
in ``_static/bkediff.css``. The table has a fixed layout and wraps long cells, so it fits the main column at any
width the book's theme gives it.
"""
from __future__ import annotations

import html
import re

COLUMNS = ("id", "claim", "paper", "measured", "status")
# column widths (the status column is sized for the longest badge, "ill-defined in the paper")
_WIDTHS = ("3.2em", None, "17%", "27%", "9.4em")


def status_parts(status: str) -> tuple[str, str]:
    """A row's status split into the status proper and its qualifier: ``"partly (stale: ...)"`` ->
    ``("partly", "stale: ...")``."""
    base, _, rest = status.partition(" (")
    return base.strip(), rest.rstrip(")").strip()


def status_badge(status: str) -> str:
    """The status as a badge: ``<span class="claim-status claim-status-<slug>">``, a *stale* mark after it."""
    base, qualifier = status_parts(status)
    slug = re.sub(r"[^a-z]+", "-", base.lower()).strip("-") or "unknown"
    badge = (f'<span class="claim-status claim-status-{slug}" title="{html.escape(status)}">'
             f"{html.escape(base)}</span>")
    if qualifier.startswith("stale"):
        badge += f' <span class="claim-stale" title="{html.escape(qualifier)}">stale</span>'
    return badge


def render_html(rows: list[dict], sections: dict[str, str] | None = None) -> str:
    """The claims table. `rows`: `claims_table()` rows; `sections`: claim id -> part (a header row per part)."""
    esc = html.escape
    out = ['<table class="claims-report">', "<colgroup>"]
    out += [f'<col style="width: {w}">' if w else "<col>" for w in _WIDTHS]
    out += ["</colgroup>", "<thead><tr>" + "".join(f"<th>{c}</th>" for c in COLUMNS) + "</tr></thead>", "<tbody>"]
    part = None
    for r in rows:
        if sections and sections.get(r["id"]) != part:
            part = sections.get(r["id"])
            out.append(f'<tr class="claims-part"><th colspan="{len(COLUMNS)}">{esc(part or "")}</th></tr>')
        more = [f"<dt>run</dt><dd>{esc(r['run'])}</dd>", f"<dt>status</dt><dd>{esc(r['status'])}</dd>"]
        if r.get("note"):
            more.append(f"<dt>note</dt><dd>{esc(r['note'])}</dd>")
        if r.get("chapter"):
            more.append(f'<dt>chapter</dt><dd><a href="{esc(r["chapter"])}.html">{esc(r["chapter"])}</a></dd>')
        details = ('<details class="claim-more"><summary>run, seeds, note</summary>'
                   f'<dl>{"".join(more)}</dl></details>')
        out.append(f'<tr id="claim-{esc(r["id"])}"><td class="claim-id">{esc(r["id"])}</td>'
                   f"<td>{esc(r['claim'])}{details}</td><td>{esc(r['paper'])}</td>"
                   f"<td>{esc(r['measured'])}</td><td>{status_badge(r['status'])}</td></tr>")
    out += ["</tbody>", "</table>"]
    return "\n".join(out)
