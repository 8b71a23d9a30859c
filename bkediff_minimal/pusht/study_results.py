"""The recorded PushT study read back (`load_recorded`, `recorded_study`: what every figure, table and claim of the
recorded study reads) and a retrained unit compared with it (`compare_recorded`). Writing the record is
`study_record`'s; this module reads only, and imports no claim rule.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..experiments.artifacts import read_arrays, read_json_file, read_state_file
from ..experiments.canary import OK_STATUSES
from ..experiments.recorded import read_provenance, status
from ..paths import results_root
from .study import EXPERIMENT, PushTStudyConfig, parse_unit, study_root, unit_name


def missing_units(study: dict) -> list[str]:
    """Planned units ('arm:seed') of `study` that have not finished."""
    have = {f"{u['arm']}:{u['seed']}" for u in study["units"]}
    return [u for u in study["planned"] if u not in have]


def load_recorded(experiment: str = EXPERIMENT) -> dict | None:
    """The recorded study (``results/pusht/summary.json`` plus provenance), or None if there is none."""
    p = results_root() / experiment / "summary.json"
    if not p.exists():
        return None
    s = read_json_file(p, "the recorded study's summary")
    s["provenance"] = read_provenance(experiment)
    s["standing"] = status(experiment)
    s["stale"] = s["standing"]["status"] not in OK_STATUSES
    s["curves"] = read_json_file(results_root() / experiment / "curves.json", "the recorded study's curves")
    s["episodes"] = read_arrays(results_root() / experiment / "episodes.npz", "the recorded study's episodes")
    wj = results_root() / experiment / "weights" / "weights.json"
    s["weights"] = read_json_file(wj, "the recorded weights' index") if wj.exists() else {}
    return s


def recorded_study(experiment: str = EXPERIMENT) -> dict | None:
    """The recorded study rebuilt as a `collect`-like dict (units with train/eval/diag), plus 'episodes' (the
    per-episode and per-call arrays of ``episodes.npz``), 'summary', 'provenance', 'weights' and 'stale'; None if
    nothing is recorded. Every figure and claim function takes it like a live study."""
    rec = load_recorded(experiment)
    if rec is None:
        return None
    S = rec["sampler"]
    ep = rec["episodes"]
    ss = rec["config"]["score_steps"]
    units = []
    for u in rec["units"]:
        n = u["name"]
        hist = rec["curves"][n]["history"]
        batch = int(round(u["train"]["samples"] / hist["step"][-1]))
        train = dict(u["train"], history=hist, config=u["train"].get("config", {"batch_size": batch}))
        evals = {}
        for s, e in u["eval"].items():
            mr = ep.get(f"{n}/max_reward") if s == S else ep.get(f"{n}/{s}/max_reward")
            d = dict(e, success_curve=rec["curves"][n]["success_curve"][s])
            if mr is not None:
                d["max_reward"] = mr.astype(float).tolist()
            if s == S:
                st = ep[f"{n}/success_step"].astype(int)
                d["success_step"] = st.tolist()
                d["success"] = ((st > 0) & (st <= ss)).tolist()
            evals[s] = d
        diag = dict(u["diag"], **{f"{k}_episode": ep[f"{n}/{k}_episode"].astype(float).tolist()
                                   for k in ("rev", "rev_cm", "fwd", "drift")})
        units.append(dict(name=n, arm=u["arm"], seed=u["seed"], train=train, eval=evals, diag=diag,
                          done={"source_hash": u["source_hash"], "finished": u["finished"]}, note=u.get("note", "")))
    return {"units": units, "planned": rec["planned"], "complete": rec["complete"], "sampler": S,
            "obs": rec["config"].get("obs", "state"),
            "samplers": rec["config"]["samplers"], "score_steps": ss, "max_steps": rec["config"]["max_steps"],
            "episodes": ep, "summary": rec, "provenance": rec["provenance"], "weights": rec["weights"],
            "stale": rec["stale"]}


# ------------------------------------------------------------------- a retrained unit against the record
def _max_abs_diff(a, b) -> float:
    """Largest |a - b| over two equal-length sequences of numbers (NaN where both are NaN counts as equal);
    inf when the lengths differ."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return float("inf")
    both_nan = np.isnan(a) & np.isnan(b)
    d = np.abs(np.where(both_nan, 0.0, a - b))
    return float(np.max(d)) if d.size else 0.0


def compare_recorded(cfg: PushTStudyConfig, root: str | Path | None = None) -> list[dict]:
    """Every unit of `cfg`'s plan trained in `root` (default the study's work folder) against the recorded study.

    A unit trained again with the recorded config on the machine that recorded it reproduces the recorded one
    bit for bit (one thread, the same seeds: training on one CPU is deterministic), which makes its weights the
    recorded unit's weights; on another CPU the comparison says whether it does. Per unit that the record holds
    and `root` has started: the largest absolute difference of the training history (every key but the wall
    time, every epoch reached so far: a unit still training is compared on its checkpoint's prefix), and for a
    finished unit of the per-episode max reward of every sampler and of the per-episode residuals (rounded first
    to the precision the record keeps them at, float32). 'identical' is True when every difference is exactly 0.
    """
    experiment = cfg.experiment
    rec = load_recorded(experiment)
    if rec is None:
        raise FileNotFoundError(f"no recorded study under {results_root() / experiment}")
    root = Path(root) if root is not None else study_root("full", cfg.obs)
    recorded = {u["name"]: u for u in rec["units"]}
    ep, S = rec["episodes"], rec["sampler"]
    rows = []
    for unit in cfg.plan:
        name = unit_name(*parse_unit(unit))
        work = root / name
        if name not in recorded or not work.is_dir():
            continue
        rec_hist = rec["curves"][name]["history"]
        if (work / "train.json").exists():
            hist, state = json.loads((work / "train.json").read_text())["history"], "trained"
        elif (work / "ckpt.pt").exists():
            # a work folder is what machines share: read as tensors and plain data only, never unpickled code
            hist, state = read_state_file(work / "ckpt.pt")["history"], "training"
        else:
            continue
        n = len(hist["step"])
        if n == 0:
            continue
        diffs = {"history": max(_max_abs_diff(hist[k][:n], rec_hist[k][:n]) for k in rec_hist
                                if k != "wall_s")}  # the clock is the one reading that may differ
        if (work / "done").exists():
            state = "done"
            for s in recorded[name]["eval"]:
                mine = json.loads((work / f"eval_{s}.json").read_text())["max_reward"]
                theirs = ep[f"{name}/max_reward"] if s == S else ep[f"{name}/{s}/max_reward"]
                diffs[f"max_reward {s}"] = _max_abs_diff(np.asarray(mine).astype(theirs.dtype), theirs)
            diag = json.loads((work / "diag.json").read_text())
            for k in ("rev", "rev_cm", "fwd"):
                theirs = ep[f"{name}/{k}_episode"]
                diffs[f"{k}_episode"] = _max_abs_diff(np.asarray(diag[f"{k}_episode"]).astype(theirs.dtype), theirs)
        rows.append(dict(unit=name, state=state, epochs=n, epochs_recorded=len(rec_hist["step"]), diffs=diffs,
                         identical=all(v == 0.0 for v in diffs.values())))
    return rows


def format_comparison(rows: list[dict]) -> str:
    """One line per compared unit (`compare_recorded`)."""
    if not rows:
        return "no unit of the recorded study has been trained in this work folder"
    lines = []
    for r in rows:
        worst = max(r["diffs"].items(), key=lambda kv: kv[1])
        what = "identical" if r["identical"] else f"DIFFERS (largest: {worst[0]} by {worst[1]:.3g})"
        lines.append(f"{r['unit']:22s} {r['state']:8s} epochs {r['epochs']}/{r['epochs_recorded']}: {what}; compared "
                     + ", ".join(r["diffs"]))
    return "\n".join(lines)
