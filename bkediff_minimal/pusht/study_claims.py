"""The readings of the PushT claims P1-P13, P15, P16 from a study: `claims` collects the numbers each claim's rule
(`claims.pusht`) decides on, and returns the claim records."""
from __future__ import annotations

import math

import numpy as np

from ..claims import decide
from ..claims.pusht import P12_HIGH, P12_LOW
from ..claims.stats import binomial_se, stat
from .arms import HEADLINE
from .policy import DiffusionPolicy
from .protocol import arm_seeds, pooled_difference, recorded_protocol
from .study_stats import ALPHA_ARMS, CM_ARM, CM_XI_ARM, MSE_ARM, ZERO_ALPHA_ARM, arm_metric, arm_units, failure_auroc
from .train import PolicyTrainConfig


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
    fa = failure_auroc(study, "rev", failure)
    rr, fail = fa["scores"], fa["failed"]
    hi, lo = rr > P12_HIGH, rr < P12_LOW
    return {"auroc_within": fa["within"], "auroc_within_se": fa["within_se"], "auroc_pooled": fa["pooled"],
            "n_arms_within": fa["n_arms_within"], "n_above": int(hi.sum()),
            "fail_above": float(np.mean(fail[hi])) if hi.any() else float("nan"), "n_below": int(lo.sum()),
            "succeed_below": float(np.mean(~fail[lo])) if lo.any() else float("nan")}


def _protocol_readings(study: dict) -> dict:
    """For the recorded study: the recorded evaluation protocol's differences CM - MSE, each arm pooled over every
    seed of it the protocol scored and paired over the same episodes (`pusht.protocol.pooled_difference`):
    {'score' | 'success': {convention: interval}}; {} for a live study or without a recorded protocol."""
    if "summary" not in study or study.get("obs", "state") != "state":  # a live study's own policies, or the
        return {}  # vision study's: not the recorded state policies the protocol scored
    rec = recorded_protocol()
    if rec is None or CM_ARM not in rec["config"]["arms"] or MSE_ARM not in rec["config"]["arms"]:
        return {}
    cfg, ep, units = rec["cfg"], rec["episodes"], rec["policies"]
    out = {}
    for what, key in (("score", "max_reward"), ("success", "success")):
        out[what] = {}
        for conv in cfg.conventions:
            m = arm_seeds(ep, cfg, units, conv, key)
            seeds = {a: sorted(u["seed"] for u in units.values() if u["arm"] == a) for a in (CM_ARM, MSE_ARM)}
            out[what][conv] = {**pooled_difference(m[CM_ARM], m[MSE_ARM]), "seeds_a": seeds[CM_ARM],
                               "seeds_b": seeds[MSE_ARM]}
    return out


def claims(study: dict) -> list[dict]:
    """Claim records (dicts for `report.record`) for every PushT claim the collected `study` can answer.

    This function only collects the numbers; each status, measured text and note comes from the claim's rule in
    `bkediff_minimal.claims.pusht`. A claim whose arms are missing from the study is skipped (the report then
    shows it as not yet measured).
    """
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
        out.append(decide("P8", train_cm=metric(CM_ARM, "final_train_loss"),
                          train_mse=metric(MSE_ARM, "final_train_loss"),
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
    if study.get("obs") == "image" and has(MSE_ARM):  # the vision study answers the setup claim for its setting
        out.append(_p15_image(study))
    return [d.as_record() for d in out]


def _p15_image(study: dict):
    """P15 for a vision study: its units' configuration against the paper's setup."""
    c = arm_units(study, MSE_ARM)[0]["train"]["config"]
    cfg = PolicyTrainConfig(**{k: v for k, v in c.items() if k != "__class__"})
    paper = PolicyTrainConfig.for_profile("paper", obs="image")
    count = lambda spec: sum(p.numel() for p in DiffusionPolicy(spec).model.unet.parameters())  # noqa: E731
    arms = list(dict.fromkeys(u["arm"] for u in study["units"]))
    return decide("P15", params=count(cfg.policy_spec()), paper_profile_params=count(paper.policy_spec()), lr=cfg.lr,
                  paper_profile_lr=paper.lr, t_p=cfg.pred_horizon, observation="image", encoder=cfg.encoder,
                  seeds_finished={a: len(arm_units(study, a)) for a in arms}, headline_arms=HEADLINE)
