"""Summaries of the PushT study, its recorded result under ``results/pusht/``, and the claims P1-P13, P15, P16.

`collect` gathers the finished units of a study folder (`pusht.study`), `arm_table` gives per arm the mean and
seed spread of every headline metric, `claims` turns a collected study into claim records (measured value,
status and note from the numbers, by the rules written next to each claim), and `record` writes the recorded
result: ``summary.json`` (arms and units), ``curves.json`` (training histories and success curves),
``episodes.npz`` (per-episode traces), the EMA weights of the best seed of the white-MSE, colored-CM,
colored-CM-xi and colored-MSE arms (``weights/<arm>.pt``), ``provenance.json`` and ``claims/<id>.json``. A unit
folder may hold a ``note.txt`` (what a reader must know about that unit, e.g. an interruption that inflates its
wall time); the record carries it. Only the study command (``python -m bkediff_minimal pusht-study --record``)
calls `record`.

Uncertainty: an arm's spread is the standard deviation over its seeds; with one seed we fall back on the standard
error over its 50 episodes (stated as such). Two arms differ "clearly" when their mean difference exceeds twice the
standard error of the difference.
"""
from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..paths import results_root
from .study import (EXPERIMENT, PushTStudyConfig, load_unit, parse_sampler, parse_unit,
                    study_root, unit_name)

MSE_ARM, CM_ARM, CM_XI_ARM, ZERO_ALPHA_ARM = "white-mse", "colored-cm", "colored-cm-xi", "colored-mse"
ALPHA_ARMS = {0.0: "colored-mse", 0.15: "colored-mixed0.15", 0.25: "colored-mixed0.25", 0.5: "colored-mixed0.5",
              0.75: "colored-mixed0.75", 0.85: "colored-mixed0.85", 1.0: "colored-cm"}


# ------------------------------------------------------------------------------------------- collect
def collect(cfg: PushTStudyConfig, root: str | Path) -> dict:
    """The finished units of `cfg.plan` under `root`: {'units': [...], 'planned', 'complete', 'sampler'}."""
    root = Path(root)
    units = []
    for u in cfg.plan:
        arm, seed = parse_unit(u)
        w = root / unit_name(arm, seed)
        if (w / "done").exists():
            d = load_unit(w)
            d.update(arm=arm, seed=seed)
            units.append(d)
    return {"units": units, "planned": list(cfg.plan), "complete": len(units) == len(cfg.plan),
            "sampler": cfg.samplers[0], "samplers": list(cfg.samplers), "score_steps": cfg.score_steps,
            "max_steps": cfg.max_steps}


def _stat(values, episode_sd: float | None = None, n_episodes: int = 0) -> dict:
    v = np.asarray(values, float)
    n = int(np.isfinite(v).sum())
    mean = float(np.nanmean(v)) if n else float("nan")
    if n > 1:
        sd = float(np.nanstd(v, ddof=1))
        se, kind = sd / math.sqrt(n), "seeds"
    else:
        sd = float("nan")
        se = (episode_sd / math.sqrt(n_episodes)) if (episode_sd is not None and n_episodes) else float("nan")
        kind = "episodes"
    return {"mean": mean, "sd": sd, "se": se, "se_over": kind, "n": n, "values": v.tolist()}


def arm_units(study: dict, arm: str) -> list[dict]:
    return [u for u in study["units"] if u["arm"] == arm]


def arm_metric(study: dict, arm: str, key: str, sampler: str | None = None) -> dict:
    """Mean, seed sd and standard error of one metric of `arm`.

    Keys: eval metrics ('score', 'success_rate', 'score_long', 'success_rate_long'), diag metrics ('rev_mean',
    'rev_cm_mean', 'fwd_mean', 'drift_mean', '<k>_auroc_failure') and training ('final_train_loss',
    'final_val_mse', 'final_ema_val_mse', 'final_ema_val_loss', 'train_wall_s', 'samples_per_s').
    """
    s = sampler or study["sampler"]
    us = arm_units(study, arm)
    if not us:
        return _stat([])
    if key in ("score", "success_rate", "score_long", "success_rate_long"):
        vals = [u["eval"][s][key] for u in us]
        per_ep = {"score": "max_reward", "success_rate": "success"}.get(key)
        ep_sd = float(np.std(np.asarray(us[0]["eval"][s][per_ep], float), ddof=1)) if per_ep and len(us) == 1 else None
        return _stat(vals, ep_sd, us[0]["eval"][s]["n_episodes"])
    if key.startswith("final_"):
        return _stat([u["train"]["history"][key[len("final_"):]][-1] for u in us])
    if key in ("train_wall_s", "samples_per_s", "fraction_of_peak", "train_tflop"):
        return _stat([u["train"][key.replace("train_wall_s", "wall_s")] for u in us])
    vals = [u["diag"][key] for u in us]
    ep = [np.asarray(u["diag"][key.replace("_mean", "_episode")], float) for u in us] if key.endswith("_mean") else []
    ep_sd = float(np.nanstd(ep[0], ddof=1)) if len(us) == 1 and ep else None
    return _stat(vals, ep_sd, len(ep[0]) if ep else 0)


def arm_order(arms) -> list[str]:
    """Arms in reading order: white-MSE, then the colored arms by alpha (MSE = 0, mixed, CM = 1), then the others."""
    arms = list(dict.fromkeys(arms))
    alpha = {a: k for k, a in ALPHA_ARMS.items()}
    key = lambda a: (0, 0.0) if a == MSE_ARM else (1, alpha[a]) if a in alpha else (2, 0.0)  # noqa: E731
    return sorted(arms, key=lambda a: (key(a), arms.index(a)))


def arm_table(study: dict) -> list[dict]:
    """One row per arm present: seeds and the mean (sd over seeds) of the headline metrics."""
    keys = ("score", "success_rate", "score_long", "success_rate_long", "rev_mean", "rev_cm_mean", "fwd_mean",
            "drift_mean", "rev_auroc_failure", "final_ema_val_mse", "final_train_loss", "train_wall_s")
    arms = arm_order(u["arm"] for u in study["units"])
    rows = []
    for arm in arms:
        row = {"arm": arm, "seeds": [u["seed"] for u in arm_units(study, arm)]}
        for k in keys:
            row[k] = arm_metric(study, arm, k)
        for s in study["samplers"][1:]:
            row[f"{s}/score"] = arm_metric(study, arm, "score", s)
        rows.append(row)
    return rows


def format_arm_table(study: dict) -> str:
    """The arm table as Markdown (mean ± sd over seeds; one seed: ± episode standard error, marked *)."""
    def f(st, digits=3):
        if not st["n"]:
            return "—"
        if st["se_over"] == "seeds":
            return f"{st['mean']:.{digits}f} ± {st['sd']:.{digits}f}"
        return f"{st['mean']:.{digits}f} ± {st['se']:.{digits}f}*" if np.isfinite(st["se"]) else f"{st['mean']:.{digits}f}"
    s0 = study["sampler"]
    extra = study["samplers"][1:]
    cols = ["arm", "seeds", f"score ({s0})", "success", f"score {study['max_steps']} steps",
            *[f"score ({s})" for s in extra], "residual R_rev", "drift", "AUROC(R_rev, failure)", "val MSE (EMA)",
            "train min"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in arm_table(study):
        lines.append("| " + " | ".join([r["arm"], ",".join(map(str, r["seeds"])), f(r["score"]), f(r["success_rate"], 2),
                                        f(r["score_long"]), *[f(r[f"{s}/score"]) for s in extra], f(r["rev_mean"]),
                                        f(r["drift_mean"]), f(r["rev_auroc_failure"], 2),
                                        f(r["final_ema_val_mse"], 4),
                                        f"{r['train_wall_s']['mean'] / 60:.0f}"]) + " |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- claims
def _diff(a: dict, b: dict) -> tuple[float, float]:
    """(mean_a - mean_b, standard error of the difference)."""
    return a["mean"] - b["mean"], math.sqrt(a["se"] ** 2 + b["se"] ** 2)


def arm_difference(study: dict, a: str, b: str, key: str = "score") -> tuple[float, float]:
    """(mean of arm `a` - mean of arm `b`, its standard error) for one metric (see `arm_metric`)."""
    return _diff(arm_metric(study, a, key), arm_metric(study, b, key))


FAILURES = {"no_success": "no success within the protocol's steps",
            "max_reward": "max reward < 0.5 (the paper's definition)"}


def failed_episodes(study: dict, unit: dict, failure: str = "no_success") -> np.ndarray:
    """Per episode of `unit` (headline sampler): did it fail? `failure`: 'no_success' (no success within the
    protocol's steps) or 'max_reward' (max reward < 0.5, the paper's definition)."""
    e = unit["eval"][study["sampler"]]
    if failure == "no_success":
        return ~np.asarray(e["success"], bool)
    if failure == "max_reward":
        return np.asarray(e["max_reward"], float) < 0.5
    raise ValueError(f"failure={failure!r}; expected one of {sorted(FAILURES)}")


def failure_auroc(study: dict, key: str = "rev", failure: str = "no_success") -> dict:
    """AUROC of each rollout's mean `key` ('rev', 'rev_cm', 'fwd', 'drift') as a score for failure
    (`failed_episodes`; default no success within the protocol): per arm ({arm: (auroc, n rollouts, n failures)};
    NaN when an arm has one outcome only), 'within' (the per-arm AUROCs averaged with weights n over arms with both
    outcomes, with its Hanley-McNeil standard error 'within_se') and 'pooled' (all rollouts together, which also
    ranks arms against each other)."""
    from ..claims.stats import auroc_se
    from .diagnostics import auroc

    per, scores, fails = {}, [], []
    for arm in dict.fromkeys(u["arm"] for u in study["units"]):
        us = arm_units(study, arm)
        sc = np.concatenate([np.asarray(u["diag"][f"{key}_episode"], float) for u in us])
        fl = np.concatenate([failed_episodes(study, u, failure) for u in us])
        per[arm] = (auroc(sc, fl), len(fl), int(fl.sum()))
        scores.append(sc)
        fails.append(fl)
    ok = [(a, n, k) for a, n, k in per.values() if np.isfinite(a)]
    tot = sum(n for _, n, _ in ok)
    within = sum(a * n for a, n, _ in ok) / tot if ok else float("nan")
    within_se = math.sqrt(sum((n / tot * auroc_se(a, k, n - k)) ** 2 for a, n, k in ok)) if ok else float("nan")
    sc, fl = (np.concatenate(scores), np.concatenate(fails)) if scores else (np.zeros(0), np.zeros(0, bool))
    return {"per_arm": per, "within": float(within), "within_se": float(within_se), "n_arms_within": len(ok),
            "pooled": auroc(sc, fl) if len(sc) else float("nan"), "scores": sc, "failed": fl, "failure": failure}


def _seeds_str(study: dict, arms) -> str:
    return "; ".join(f"{a}: {','.join(str(u['seed']) for u in arm_units(study, a))}" for a in arms
                     if arm_units(study, a))


def _curve(study: dict, arm: str) -> np.ndarray | None:
    us = arm_units(study, arm)
    if not us:
        return None
    return np.mean([np.asarray(u["eval"][study["sampler"]]["success_curve"], float) for u in us], axis=0)


def val_loss_readings(study: dict, arm: str) -> dict:
    """Three readings of how much `arm`'s own validation loss varies over the second half of training, each a stat
    over seeds: 'sd' (its standard deviation), 'abs' (rms epoch-to-epoch change), 'rel' (rms relative change)."""
    from ..claims.stats import stat

    per = {"sd": [], "abs": [], "rel": []}
    for u in arm_units(study, arm):
        v = np.asarray(u["train"]["history"]["val_loss"], float)
        v = v[len(v) // 2:]
        if len(v) > 2:
            per["sd"].append(float(np.std(v, ddof=1)))
            per["abs"].append(float(np.sqrt(np.mean(np.diff(v) ** 2))))
            per["rel"].append(float(np.sqrt(np.mean((np.diff(v) / v[:-1]) ** 2))))
    return {k: stat(vals) for k, vals in per.items()}


def _window_gains(study: dict, edges) -> tuple[list[float], list[float]]:
    """Growth of the CM - MSE success advantage per window of steps, from the mean success curves, and its
    standard error from the share of episodes first succeeding in each window (binomial, per arm)."""
    from ..claims.stats import binomial_se

    cm_c, ms_c = _curve(study, CM_ARM), _curve(study, MSE_ARM)
    adv = cm_c - ms_c
    gains = [float(adv[b - 1] - (adv[a - 1] if a else 0.0)) for a, b in zip(edges[:-1], edges[1:])]
    ses = []
    for a, b in zip(edges[:-1], edges[1:]):
        var = 0.0
        for arm in (CM_ARM, MSE_ARM):
            st = np.concatenate([np.asarray(u["eval"][study["sampler"]].get("success_step", []), int)
                                 for u in arm_units(study, arm)])
            if not len(st):
                var = float("nan")
                break
            var += binomial_se(float(np.mean((st > a) & (st <= b))), len(st)) ** 2
        ses.append(math.sqrt(var) if np.isfinite(var) else float("nan"))
    return gains, ses


def _p12_reading(study: dict, failure: str) -> dict:
    from ..claims.pusht import P12_HIGH, P12_LOW

    fa = failure_auroc(study, "rev", failure)
    rr, fail = fa["scores"], fa["failed"]
    hi, lo = rr > P12_HIGH, rr < P12_LOW
    return {"auroc_within": fa["within"], "auroc_within_se": fa["within_se"], "auroc_pooled": fa["pooled"],
            "n_arms_within": fa["n_arms_within"], "n_above": int(hi.sum()),
            "fail_above": float(np.mean(fail[hi])) if hi.any() else float("nan"), "n_below": int(lo.sum()),
            "succeed_below": float(np.mean(~fail[lo])) if lo.any() else float("nan")}


def _protocol_readings(study: dict) -> dict:
    """For the recorded study: the recorded evaluation protocol's paired differences CM - MSE of its shipped
    policies ({'score' | 'success': {convention: interval}}, `pusht.protocol`); {} for a live study or without a
    recorded protocol."""
    from .protocol import paired_difference, recorded_protocol

    if "summary" not in study:  # a live study: its own policies, not the shipped ones the protocol scored
        return {}
    rec = recorded_protocol()
    if rec is None or CM_ARM not in rec["config"]["arms"] or MSE_ARM not in rec["config"]["arms"]:
        return {}
    ep = rec["episodes"]
    return {what: {conv: paired_difference(ep[f"{CM_ARM}/{conv}/{key}"], ep[f"{MSE_ARM}/{conv}/{key}"])
                   for conv in rec["config"]["conventions"]}
            for what, key in (("score", "max_reward"), ("success", "success"))}


def claims(study: dict) -> list[dict]:
    """Claim records (dicts for `report.record`) for every PushT claim the collected `study` can answer.

    This function only collects the numbers; each status, measured text and note comes from the claim's rule in
    `bkediff_minimal.claims.pusht`. A claim whose arms are missing from the study is skipped (the report then
    shows it as not yet measured).
    """
    from ..claims import decide

    out = []
    has = lambda *arms: all(arm_units(study, a) for a in arms)  # noqa: E731
    S = study["sampler"]
    metric = lambda arm, key: arm_metric(study, arm, key)  # noqa: E731

    paired = _protocol_readings(study)
    if has(MSE_ARM, CM_ARM):
        out.append(decide("P1", cm=metric(CM_ARM, "score"), mse=metric(MSE_ARM, "score"),
                          xi=metric(CM_XI_ARM, "score") if has(CM_XI_ARM) else None,
                          protocol=f"{study['score_steps']}-step episodes, sampler {S}", paired=paired.get("score"),
                          seeds=_seeds_str(study, (CM_ARM, MSE_ARM, CM_XI_ARM))))
    alphas = [a for a in sorted(ALPHA_ARMS) if has(ALPHA_ARMS[a])]
    res = {a: metric(ALPHA_ARMS[a], "rev_mean") for a in alphas}
    def optional(arm, key):  # a metric every unit of `arm` carries, else None
        us = arm_units(study, arm)
        return metric(arm, key) if us and all(key in u["diag"] for u in us) else None

    if 0.0 in res:
        out.append(decide("P2", colored_mse=res[0.0], white_mse=optional(MSE_ARM, "rev_mean"),
                          drift_colored_mse=optional(ZERO_ALPHA_ARM, "drift_mean"),
                          drift_white_mse=optional(MSE_ARM, "drift_mean"),
                          seeds=_seeds_str(study, (ZERO_ALPHA_ARM, MSE_ARM))))
        for a, cid in ((0.15, "P3"), (0.25, "P4"), (0.5, "P5"), (1.0, "P6")):
            if a in res:
                out.append(decide(cid, residual=res[a], base=res[0.0],
                                  seeds=_seeds_str(study, (ALPHA_ARMS[a], ALPHA_ARMS[0.0]))))
    if len(alphas) >= 4:
        sd = _seeds_str(study, [ALPHA_ARMS[a] for a in alphas])
        out.append(decide("P7", alphas=alphas, residuals=res, seeds=sd))
        out.append(decide("P16", alphas=alphas, residual_means=[res[a]["mean"] for a in alphas], seeds=sd))
    if has(MSE_ARM, CM_ARM):
        sd = _seeds_str(study, (CM_ARM, MSE_ARM))
        xi = has(CM_XI_ARM)
        out.append(decide("P8", train_cm=metric(CM_ARM, "final_train_loss"), train_mse=metric(MSE_ARM, "final_train_loss"),
                          val_cm=metric(CM_ARM, "final_ema_val_mse"), val_mse=metric(MSE_ARM, "final_ema_val_mse"),
                          train_xi=metric(CM_XI_ARM, "final_train_loss") if xi else None,
                          val_xi=metric(CM_XI_ARM, "final_ema_val_mse") if xi else None, seeds=sd))
        out.append(decide("P9", mse=val_loss_readings(study, MSE_ARM), cm=val_loss_readings(study, CM_ARM), seeds=sd))
        k = study["score_steps"]
        cm_c, ms_c = _curve(study, CM_ARM), _curve(study, MSE_ARM)
        out.append(decide("P10", cm=metric(CM_ARM, "success_rate"), mse=metric(MSE_ARM, "success_rate"),
                          area_cm=float(cm_c[:k].mean()), area_mse=float(ms_c[:k].mean()), steps=k,
                          paired=paired.get("success"), seeds=sd))
        T = len(cm_c)
        edges = [0, 100, 200, 300, T] if T > 300 else [0, T // 3, 2 * T // 3, T]
        gains, ses = _window_gains(study, edges)
        out.append(decide("P11", edges=edges, gains=gains, ses=ses, seeds=sd))
    if study["units"] and all("max_reward" in u["eval"][S] for u in study["units"]):
        arms = list(dict.fromkeys(u["arm"] for u in study["units"]))
        n = int(sum(len(u["diag"]["rev_episode"]) for u in study["units"]))
        out.append(decide("P12", paper=_p12_reading(study, "max_reward"), no_success=_p12_reading(study, "no_success"),
                          n=n, steps=study["score_steps"], seeds=_seeds_str(study, arms)))
    if has(MSE_ARM, CM_ARM) and any(has(ALPHA_ARMS[a]) for a in (0.5, 0.75)):
        mixed = {a: metric(ALPHA_ARMS[a], "score") for a in (0.5, 0.75) if has(ALPHA_ARMS[a])}
        out.append(decide("P13", mse=metric(MSE_ARM, "score"), cm=metric(CM_ARM, "score"), mixed=mixed,
                          seeds=_seeds_str(study, [MSE_ARM, CM_ARM] + [ALPHA_ARMS[a] for a in mixed])))
    return [d.as_record() for d in out]


# ---------------------------------------------------------------------------------------------- record
def record(cfg: PushTStudyConfig, root: str | Path | None = None, profile: str = "full",
           weights_arms=(MSE_ARM, CM_ARM, CM_XI_ARM, ZERO_ALPHA_ARM), max_weight_mb: float = 5.0) -> str:
    """Write the finished units of the study as the recorded result ``results/pusht/`` (see module docstring).

    May run before the plan is complete: the summary lists planned and finished units, and the claims are those
    the finished units answer. Returns a one-paragraph description of what was written.
    """
    from ..experiments.canary import experiment as recorded_experiment, record as record_canary
    from ..experiments.recorded import write_provenance
    from .study import unit_source_hash

    root = Path(root) if root else study_root(profile)
    study = collect(cfg, root)
    if not study["units"]:
        raise ValueError(f"no finished unit under {root}; run the study first")
    out = results_root() / EXPERIMENT
    out.mkdir(parents=True, exist_ok=True)
    S = study["sampler"]
    current = unit_source_hash()
    units = []
    for u in study["units"]:
        t = u["train"]
        units.append(dict(name=u["name"], arm=u["arm"], seed=u["seed"],
                          train={k: t[k] for k in ("wall_s", "samples_per_s", "samples", "flops_per_sample",
                                                   "train_tflop", "matmul_peak_gflops", "fraction_of_peak",
                                                   "torch_threads", "host", "load_avg")},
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
    write_provenance(EXPERIMENT, cfg, recorded_experiment(EXPERIMENT).produced_by, wall + eval_wall, training_wall_s=wall,
                     eval_and_diagnostics_wall_s=eval_wall, training_tflop=tflop,
                     units_finished=len(study["units"]), units_planned=len(study["planned"]),
                     complete=study["complete"], rollouts_shown=best_states,
                     units_with_other_source=[u["name"] for u in units if not u["source_current"]],
                     command=f"python -m bkediff_minimal pusht-study --profile {profile} --jobs 2 (then --record)")
    ids = record_claims(study, profile)
    record_canary(EXPERIMENT)
    return (f"recorded {len(study['units'])}/{len(study['planned'])} units to {out}: training {wall / 3600:.2f} h "
            f"({tflop:.0f} TFLOP), evaluation + diagnostics {eval_wall / 3600:.2f} h; weights "
            f"{sorted(weights)}; claims {ids}")


def record_claims(study: dict, profile: str = "full") -> list[str]:
    """Write the claims `study` answers as the recorded study's claim records (``results/pusht/claims/``),
    replacing the earlier ones; a partial study's notes name the units not run. Returns the ids written."""
    from ..claims import record_decisions

    folder = results_root() / EXPERIMENT / "claims"
    for f in folder.glob("*.json") if folder.exists() else []:
        f.unlink()  # claims of an earlier record that the current units may no longer answer
    suffix = "" if study["complete"] else (f" Partial study: {len(study['units'])} of {len(study['planned'])} units "
                                           f"finished (not run: {', '.join(missing_units(study))}).")
    cl = claims(study)
    record_decisions(cl, experiment=EXPERIMENT, profile=profile, recorded=True, note_suffix=suffix,
                     produced_by=[record])
    return [c["id"] for c in cl]


def rederive_recorded_claims() -> list[str]:
    """Recompute the recorded study's claims from its recorded files (``summary.json``, ``curves.json``,
    ``episodes.npz``; the unit folders are not needed) with today's claim rules, and rewrite
    ``results/pusht/claims/``. The study's numbers, provenance and canary are left as they are. Returns the ids."""
    study = recorded_study()
    if study is None:
        raise FileNotFoundError(f"no recorded study under {results_root() / EXPERIMENT}")
    return record_claims(study, study["summary"].get("profile", "full"))


def missing_units(study: dict) -> list[str]:
    """Planned units ('arm:seed') of `study` that have not finished."""
    have = {f"{u['arm']}:{u['seed']}" for u in study["units"]}
    return [u for u in study["planned"] if u not in have]


def _jsonable(v: Any) -> Any:
    return json.loads(json.dumps(v, default=float))


def load_recorded() -> dict | None:
    """The recorded study (``results/pusht/summary.json`` plus provenance), or None if there is none."""
    from ..experiments.recorded import read_provenance, status

    p = results_root() / EXPERIMENT / "summary.json"
    if not p.exists():
        return None
    s = json.loads(p.read_text())
    s["provenance"] = read_provenance(EXPERIMENT)
    s["standing"] = status(EXPERIMENT)
    s["stale"] = s["standing"]["status"] not in ("current", "verified", "verified (within 1e-5)")
    s["curves"] = json.loads((results_root() / EXPERIMENT / "curves.json").read_text())
    s["episodes"] = dict(np.load(results_root() / EXPERIMENT / "episodes.npz"))
    wj = results_root() / EXPERIMENT / "weights" / "weights.json"
    s["weights"] = json.loads(wj.read_text()) if wj.exists() else {}
    return s


def recorded_study() -> dict | None:
    """The recorded study rebuilt as a `collect`-like dict (units with train/eval/diag), plus 'episodes' (the
    per-episode and per-call arrays of ``episodes.npz``), 'summary', 'provenance', 'weights' and 'stale'; None if
    nothing is recorded. Every figure and claim function takes it like a live study."""
    rec = load_recorded()
    if rec is None:
        return None
    S = rec["sampler"]
    ep = rec["episodes"]
    ss = rec["config"]["score_steps"]
    units = []
    for u in rec["units"]:
        n = u["name"]
        hist = rec["curves"][n]["history"]
        train = dict(u["train"], history=hist, config={"batch_size": int(round(u["train"]["samples"] / hist["step"][-1]))})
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
            "samplers": rec["config"]["samplers"], "score_steps": ss, "max_steps": rec["config"]["max_steps"],
            "episodes": ep, "summary": rec, "provenance": rec["provenance"], "weights": rec["weights"],
            "stale": rec["stale"]}


def unit_arrays(study: dict) -> dict[str, np.ndarray]:
    """Per-unit arrays of a live study read from its unit folders: '<unit>/rev_call', '<unit>/drift_call' (episodes
    x calls), '<unit>/rewards' (episodes x steps, NaN after the end) and '<unit>/jerk_episode'; the recorded study
    carries the same keys in 'episodes'."""
    if "episodes" in study:
        return study["episodes"]
    out = {}
    for u in study["units"]:
        w = Path(u["dir"])
        ev = np.load(w / f"eval_{study['sampler']}.npz")
        d = np.load(w / "diag.npz")
        out[f"{u['name']}/rev_call"] = d["rev"]
        out[f"{u['name']}/rev_cm_call"] = d["rev_cm"]
        out[f"{u['name']}/drift_call"] = ev["drift"]
        out[f"{u['name']}/rewards"] = ev["rewards"]
        out[f"{u['name']}/jerk_episode"] = action_jerk(ev["actions"], ev["length"])
    return out


def action_jerk(actions: np.ndarray, lengths) -> np.ndarray:
    """Mean squared second difference of the executed actions per episode, ||a_{k+1} - 2 a_k + a_{k-1}||^2 (env
    units^2): how jittery the commanded targets are (the paper attributes MSE's failures to high-frequency
    oscillation). `actions` (N, T, 2), NaN-padded after each episode's `lengths`."""
    actions = np.asarray(actions, float)
    out = np.full(len(actions), np.nan)
    for i, L in enumerate(np.asarray(lengths, int)):
        a = actions[i, :L]
        if len(a) >= 3:
            out[i] = float(np.mean(np.sum((a[2:] - 2 * a[1:-1] + a[:-2]) ** 2, axis=-1)))
    return out


def _live_unit(args) -> str:
    import torch

    torch.set_num_threads(1)
    cfg, arm, seed = args
    from .study import run_unit_cached

    return run_unit_cached(cfg, arm, seed, show_progress=False)["name"]


def live_study(cfg: PushTStudyConfig, show_progress: bool = False, jobs: int = 1) -> dict:
    """The study of `cfg`'s plan run live through the artifact cache (`study.run_unit_cached`), as a `collect`-like
    dict: what a chapter trains in its own build (cached after the first). With ``jobs > 1`` the units train side
    by side in that many processes of one torch thread each (on 2 cores, two policies on one thread each beat one
    policy on two threads: `benchmarks/pusht_train_layout.py`)."""
    import multiprocessing as mp

    from .study import run_unit_cached

    todo = [parse_unit(u) for u in cfg.plan]
    if jobs > 1 and len(todo) > 1:
        ctx = mp.get_context("spawn")  # a fresh interpreter per unit: no inherited torch thread pool
        with ctx.Pool(min(jobs, len(todo))) as pool:
            pool.map(_live_unit, [(cfg, a, s) for a, s in todo])
    units = []
    for unit in cfg.plan:
        arm, seed = parse_unit(unit)
        u = run_unit_cached(cfg, arm, seed, show_progress=show_progress)
        u.update(name=unit_name(arm, seed), arm=arm, seed=seed)
        units.append(u)
    return {"units": units, "planned": list(cfg.plan), "complete": True, "sampler": cfg.samplers[0],
            "samplers": list(cfg.samplers), "score_steps": cfg.score_steps, "max_steps": cfg.max_steps}
