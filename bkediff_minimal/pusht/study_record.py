"""The recorded PushT studies: writing them (`record`), their claim records, and reading them back.

The state study lives under ``results/pusht/``, the vision study (image observations, ``PushTStudyConfig.obs =
'image'``) under ``results/pusht_vision/``, in the same layout; every function takes the ``experiment`` (default the
state study's, 'pusht').

`record` writes ``summary.json`` (arms and units), ``curves.json`` (training histories and success curves),
``episodes.npz`` (per-episode traces), the EMA weights of the best seed of the white-MSE, colored-CM,
colored-CM-xi and colored-MSE arms (``weights/<arm>.pt``), ``provenance.json`` and ``claims/<id>.json``. A unit
folder may hold a ``note.txt`` (what a reader must know about that unit, e.g. an interruption that inflates its
wall time); the record carries it. Only the study command (``python -m bkediff_minimal pusht-study --record``)
calls `record`. `recorded_study` rebuilds the recorded study as a study dict every statistic takes.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..claims import record_decisions
from ..experiments.artifacts import read_arrays, read_json_file, read_state_file
from ..experiments.canary import OK_STATUSES, experiment as recorded_experiment, record as record_canary
from ..experiments.recorded import read_provenance, status, write_provenance
from ..paths import results_root
from .jerk import action_jerk
from .study import EXPERIMENT, PushTStudyConfig, parse_unit, study_root, unit_name, unit_source_hash
from .study_claims import claims
from .study_stats import CM_ARM, CM_XI_ARM, MSE_ARM, ZERO_ALPHA_ARM, arm_table, arm_units, collect, format_arm_table


def record(cfg: PushTStudyConfig, root: str | Path | None = None, profile: str = "full",
           weights_arms: Sequence[str] = (MSE_ARM, CM_ARM, CM_XI_ARM, ZERO_ALPHA_ARM),
           max_weight_mb: float = 5.0) -> str:
    """Write the finished units of the study as the recorded result ``results/pusht/`` (see module docstring).

    May run before the plan is complete: the summary lists planned and finished units, and the claims are those
    the finished units answer. Returns a one-paragraph description of what was written.
    """
    experiment = cfg.experiment  # the study's recorded experiment: 'pusht' or 'pusht_vision'
    root = Path(root) if root else study_root(profile, cfg.obs)
    study = collect(cfg, root)
    if not study["units"]:
        raise ValueError(f"no finished unit under {root}; run the study first")
    out = results_root() / experiment
    out.mkdir(parents=True, exist_ok=True)
    S = study["sampler"]
    current = unit_source_hash()
    units = []
    for u in study["units"]:
        t = u["train"]
        units.append(dict(name=u["name"], arm=u["arm"], seed=u["seed"],
                          train={**{k: t[k] for k in ("wall_s", "samples_per_s", "samples", "flops_per_sample",
                                                      "train_tflop", "matmul_peak_gflops", "fraction_of_peak",
                                                      "torch_threads", "host", "load_avg")},
                                 **({"config": t["config"]} if cfg.obs == "image" else {})},  # P15 reads it
                          final={k: t["history"][k][-1] for k in ("train_loss", "val_loss", "val_mse", "ema_val_loss",
                                                                   "ema_val_mse")},
                          eval={s: {k: e[k] for k in ("score", "success_rate", "score_long", "success_rate_long",
                                                       "wall_s", "n_episodes")} for s, e in u["eval"].items()},
                          diag={k: v for k, v in u["diag"].items() if not k.endswith("_episode")},
                          source_hash=u["done"]["source_hash"], source_current=u["done"]["source_hash"] == current,
                          finished=u["done"]["finished"],
                          note=(Path(u["dir"]) / "note.txt").read_text().strip()
                          if (Path(u["dir"]) / "note.txt").exists() else ""))
    summary = dict(config=json.loads(cfg.to_json()), profile=profile, planned=study["planned"],
                   finished=[u["name"] for u in study["units"]], complete=study["complete"], sampler=S,
                   arms=arm_table(study), units=units, arm_table_markdown=format_arm_table(study))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    curves = {u["name"]: dict(history=u["train"]["history"],
                              success_curve={s: e["success_curve"] for s, e in u["eval"].items()})
              for u in study["units"]}
    (out / "curves.json").write_text(json.dumps(curves, default=float))
    arrays = {}
    for u in study["units"]:
        w = Path(u["dir"])
        n = u["name"]
        e = u["eval"][S]
        arrays[f"{n}/max_reward"] = np.asarray(e["max_reward"], np.float32)
        arrays[f"{n}/success_step"] = np.asarray(e["success_step"], np.int16)
        for s in study["samplers"][1:]:
            arrays[f"{n}/{s}/max_reward"] = np.asarray(u["eval"][s]["max_reward"], np.float32)
        for k in ("rev", "rev_cm", "fwd", "drift"):
            arrays[f"{n}/{k}_episode"] = np.asarray(u["diag"][f"{k}_episode"], np.float32)
        d = np.load(w / "diag.npz")
        arrays[f"{n}/rev_call"] = d["rev"].astype(np.float32)
        arrays[f"{n}/rev_cm_call"] = d["rev_cm"].astype(np.float32)
        ev = np.load(w / f"eval_{S}.npz")
        arrays[f"{n}/drift_call"] = ev["drift"].astype(np.float32)
        arrays[f"{n}/rewards"] = ev["rewards"].astype(np.float16)
        arrays[f"{n}/jerk_episode"] = action_jerk(ev["actions"], ev["length"]).astype(np.float32)
    best_states = {}
    (out / "weights").mkdir(exist_ok=True)
    weights = {}
    for arm in weights_arms:
        us = arm_units(study, arm)
        if not us:
            continue
        best = max(us, key=lambda u: u["eval"][S]["score"])
        src = Path(best["dir"]) / "policy.pt"
        mb = src.stat().st_size / 2 ** 20
        if mb > max_weight_mb:
            raise ValueError(f"weights of {best['name']} are {mb:.1f} MB > max_weight_mb={max_weight_mb}")
        shutil.copyfile(src, out / "weights" / f"{arm}.pt")
        weights[arm] = dict(file=f"weights/{arm}.pt", unit=best["name"], seed=best["seed"], mb=round(mb, 2),
                            score=best["eval"][S]["score"], success_rate=best["eval"][S]["success_rate"],
                            seeds_start=100000, n_episodes=best["eval"][S]["n_episodes"], sampler=S,
                            max_steps=cfg.max_steps, score_steps=cfg.score_steps)
        ev = np.load(Path(best["dir"]) / f"eval_{S}.npz")
        order = np.argsort(-np.asarray(best["eval"][S]["max_reward"]))
        pick = [int(order[0]), int(order[len(order) // 2]), int(order[-1])]  # best, median, worst rollout
        for i in pick:
            L = int(ev["length"][i])
            arrays[f"rollout/{arm}/{i}/states"] = ev["states"][i, :L + 1].astype(np.float32)
        best_states[arm] = pick
    np.savez_compressed(out / "episodes.npz", **arrays)
    (out / "weights" / "weights.json").write_text(json.dumps(weights, indent=1))
    wall = sum(u["train"]["wall_s"] for u in study["units"])
    eval_wall = sum(e["wall_s"] for u in study["units"] for e in u["eval"].values()) + \
        sum(u["diag"]["wall_s"] for u in study["units"])
    tflop = sum(u["train"]["train_tflop"] for u in study["units"])
    write_provenance(experiment, cfg, recorded_experiment(experiment).produced_by, wall + eval_wall,
                     training_wall_s=wall, eval_and_diagnostics_wall_s=eval_wall, training_tflop=tflop,
                     units_finished=len(study["units"]), units_planned=len(study["planned"]),
                     complete=study["complete"], rollouts_shown=best_states,
                     units_with_other_source=[u["name"] for u in units if not u["source_current"]],
                     command=f"python -m bkediff_minimal pusht-study --profile {profile} --jobs 2"
                             + (" --obs image" if cfg.obs == "image" else "") + " (then --record)")
    ids = record_claims(study, profile, experiment)
    record_canary(experiment)
    return (f"recorded {len(study['units'])}/{len(study['planned'])} units to {out}: training {wall / 3600:.2f} h "
            f"({tflop:.0f} TFLOP), evaluation + diagnostics {eval_wall / 3600:.2f} h; weights "
            f"{sorted(weights)}; claims {ids}")


def record_claims(study: dict, profile: str = "full", experiment: str = EXPERIMENT) -> list[str]:
    """Write the claims `study` answers as the recorded study's claim records (``results/<experiment>/claims/``),
    replacing the earlier ones; a partial study's notes name the units not run. Returns the ids written."""
    folder = results_root() / experiment / "claims"
    for f in folder.glob("*.json") if folder.exists() else []:
        f.unlink()  # claims of an earlier record that the current units may no longer answer
    suffix = "" if study["complete"] else (f" Partial study: {len(study['units'])} of {len(study['planned'])} units "
                                           f"finished (not run: {', '.join(missing_units(study))}).")
    cl = claims(study)
    record_decisions(cl, experiment=experiment, profile=profile, recorded=True, note_suffix=suffix,
                     produced_by=[record], config=(read_provenance(experiment) or {}).get("config"),
                     machine=(read_provenance(experiment) or {}).get("machine"))  # where the numbers were computed
    return [c["id"] for c in cl]


def rederive_recorded_claims(experiment: str = EXPERIMENT) -> list[str]:
    """Recompute the recorded study's claims from its recorded files (``summary.json``, ``curves.json``,
    ``episodes.npz``; the unit folders are not needed) with today's claim rules, and rewrite
    ``results/pusht/claims/``. The study's numbers, provenance and canary are left as they are. Returns the ids."""
    study = recorded_study(experiment)
    if study is None:
        raise FileNotFoundError(f"no recorded study under {results_root() / experiment}")
    return record_claims(study, study["summary"].get("profile", "full"), experiment)


def missing_units(study: dict) -> list[str]:
    """Planned units ('arm:seed') of `study` that have not finished."""
    have = {f"{u['arm']}:{u['seed']}" for u in study["units"]}
    return [u for u in study["planned"] if u not in have]


def _jsonable(v: Any) -> Any:
    return json.loads(json.dumps(v, default=float))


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
