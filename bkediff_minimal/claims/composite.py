"""The paper's composite benchmark score (Appendix, "End-to-End Benchmark and Composite Results").

    L = 0.25 (1 - L_rmse) + 0.35 L_starve + 0.25 (1 - L_s-viol) + 0.15 L_P@1

with L_rmse the normalised RMSE of the WIP forecast, L_starve the starvation-event recall, L_s-viol the safety
violation rate of the dispatch decisions and L_P@1 the bottleneck Precision@1; every input lies in [0, 1]. A
pipeline is InfDiff forecaster + residual bottleneck detector + HJ filter, or LSTM forecaster + CONWIP heuristic.

`composite_score` never fills a missing input: a missing metric (None or NaN) makes the score NaN and is named in
``missing``; ``partial`` is the sum of the terms that are present (a lower bound that must be labelled as such).
`metrics_from_records` reads the inputs measured by the forecasting and bottleneck chapters from the reproduction
report's records (claims M4, M5, M6, M10): the score combines claim records of three parts of the paper
(forecasting, bottleneck detection, HJ dispatch), so it lives beside the claims rather than in one domain.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

WEIGHTS = {"rmse": 0.25, "starve": 0.35, "safety": 0.25, "p_at_1": 0.15}
METRICS = {"rmse": "normalised RMSE (lower is better; enters as 1 - x)",
           "starve": "starvation-event recall",
           "safety": "safety violation rate (lower is better; enters as 1 - x)",
           "p_at_1": "bottleneck Precision@1"}
# The paper's own table, for display beside the measured one (paper values, not results). LSTM+CONWIP's safety
# violation rate is "N/A" there.
PAPER_TABLE = {
    "InfDiff+HJ": {"rmse": 0.124, "starve": 1.0, "safety": 0.0, "p_at_1": 1.0, "composite": 0.637},
    "LSTM+CONWIP": {"rmse": 0.092, "starve": 1.0, "safety": None, "p_at_1": 0.167, "composite": 0.564},
}


def _missing(x) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def composite_terms(rmse: float | None = None, starve: float | None = None, safety: float | None = None,
                    p_at_1: float | None = None) -> dict:
    """The four weighted terms (None where the input is missing); raises on an input outside [0, 1]."""
    vals = {"rmse": rmse, "starve": starve, "safety": safety, "p_at_1": p_at_1}
    for k, v in vals.items():
        if not _missing(v) and not 0.0 <= float(v) <= 1.0:
            raise ValueError(f"{k}={v!r} must be in [0, 1] ({METRICS[k]})")
    flip = {"rmse": True, "starve": False, "safety": True, "p_at_1": False}
    return {k: None if _missing(v) else WEIGHTS[k] * ((1.0 - float(v)) if flip[k] else float(v))
            for k, v in vals.items()}


def composite_score(rmse: float | None = None, starve: float | None = None, safety: float | None = None,
                    p_at_1: float | None = None) -> dict:
    """The composite L, its terms, the missing inputs and the partial sum of the present terms."""
    terms = composite_terms(rmse, starve, safety, p_at_1)
    missing = [k for k, t in terms.items() if t is None]
    partial = sum(t for t in terms.values() if t is not None)
    return dict(score=float("nan") if missing else partial, terms=terms, missing=missing, partial=partial)


def _pick(value, names: tuple, prefer: str = ""):
    """A number from a record's value: the value itself, or the entry of a dict whose key contains one of
    `names` (keys that also contain `prefer` first, e.g. ``recall_infdiff`` before ``precision_infdiff``)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, dict):
        number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
        for need_prefer in ((True, False) if prefer else (False,)):
            for key, v in value.items():
                k = key.lower()
                if any(n in k for n in names) and (prefer in k or not need_prefer) and number(v):
                    return float(v)
    return None


def metrics_from_records(folder: Path) -> dict:
    """Forecaster and detector inputs of both pipelines from report records ``<folder>/<id>.json``.

    M4 (normalised RMSE, InfDiff vs LSTM), M5 (starvation recall), M6 (InfDiff residual P@1), M10 (LSTM+CONWIP
    P@1). A value is taken only where the record holds a number in [0, 1] for that pipeline; everything else
    stays None (numbers outside [0, 1] are listed under ``rejected``).
    """
    recs = {}
    for cid in ("M4", "M5", "M6", "M10"):
        f = Path(folder) / f"{cid}.json"
        recs[cid] = json.loads(f.read_text()) if f.exists() else None
    val = lambda cid: None if recs[cid] is None else recs[cid].get("value")
    inf, lstm = {}, {}
    v4 = val("M4")
    if isinstance(v4, (list, tuple)) and len(v4) == 2:
        inf["rmse"], lstm["rmse"] = float(v4[0]), float(v4[1])
    elif isinstance(v4, dict):
        inf["rmse"], lstm["rmse"] = _pick(v4, ("infdiff", "inf_diff", "diffusion")), _pick(v4, ("lstm",))
    v5 = val("M5")
    if isinstance(v5, dict):
        inf["starve"] = _pick(v5, ("infdiff", "inf_diff", "diffusion"), prefer="recall")
        lstm["starve"] = _pick(v5, ("lstm",), prefer="recall")
    else:
        inf["starve"] = _pick(v5, ())
    # M6's record holds P@1 per detector; the InfDiff pipeline's detector is the residual one
    inf["p_at_1"] = _pick(val("M6"), ("residual", "p_at_1", "p@1", "precision"))
    lstm["p_at_1"] = _pick(val("M10"), ("lstm", "p_at_1", "p@1", "precision"))
    sources = {cid: (r or {}).get("profile") for cid, r in recs.items()}
    rejected = {}
    for name, d in (("InfDiff+HJ", inf), ("LSTM+CONWIP", lstm)):
        for k, v in list(d.items()):
            if v is not None and not 0.0 <= v <= 1.0:  # not a rate: never fed into the score
                rejected[f"{name}.{k}"] = v
                d[k] = None
    return {"InfDiff+HJ": inf, "LSTM+CONWIP": lstm, "sources": sources, "rejected": rejected}
