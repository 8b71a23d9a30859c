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
from ..experiments.canary import experiment as recorded_experiment, record as record_canary
from ..experiments.recorded import read_provenance, write_provenance
from ..paths import results_root
from .jerk import action_jerk
from .study import EXPERIMENT, PushTStudyConfig, study_root, unit_source_hash
from .study_claims import claims
from .study_results import (  # noqa: F401 (re-exported: the record's readers)
    compare_recorded,
    format_comparison,
    load_recorded,
    missing_units,
    recorded_study,
)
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


def _jsonable(v: Any) -> Any:
    return json.loads(json.dumps(v, default=float))
