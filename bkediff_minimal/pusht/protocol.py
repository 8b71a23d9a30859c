"""An evaluation protocol that holds across seed sets: many episodes, two seed conventions, bootstrap intervals.

Fifty episodes from one seed set, with an episode standard error, overstate how well close arms are separated: the
shipped colored-MSE policy scores 0.95 on Diffusion Policy's seeds 100000+ and noticeably less on the start states
gym-pusht's own ``reset(seed)`` draws for the same numbers. The protocol scores every shipped policy of the
recorded study, and the study's other units trained again, on `n_episodes` episodes under both conventions
(`pusht.protocol_rollouts`: the episodes, cached per policy and convention), with a percentile-bootstrap
confidence interval of the mean score (`pusht.bootstrap`), and compares arms *paired* over the same episodes (the
same start states and the same per-episode sampler seeds).

A shipped policy is its arm's best seed in the study's own 50 episodes, so its score flatters the arm. The arm is
therefore also reported pooled over every seed of it the protocol scored (`arm_table`, `arm_pairs`), with a
two-level bootstrap (`pooled_ci`, `pooled_difference`): seeds and episodes are resampled, the episodes shared by
both arms of a difference.

``python -m bkediff_minimal pusht-protocol --profile full --record`` writes ``results/pusht_protocol/``.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from ..experiments.artifacts import atomic_write_text
from ..experiments.canary import experiment as recorded_experiment, record as record_canary
from ..experiments.recorded import status, write_provenance
from ..paths import repo_root, results_root
from .bootstrap import bootstrap_ci, paired_difference, pooled_ci, pooled_difference
from .protocol_rollouts import EXPERIMENT, SHIPPED_ARMS, ProtocolConfig, evaluate_policies
from .study_plan import PushTStudyConfig, parse_unit, study_root, unit_name
from .study_results import compare_recorded, load_recorded
from .train import parse_arm

__all__ = ["CONVENTION_NAMES", "EXPERIMENT", "SHIPPED_ARMS", "ProtocolConfig", "alpha_family", "arm_pairs",
           "arm_seeds", "arm_table", "bootstrap_ci", "evaluate_policies", "evaluate_protocol", "format_arm_table",
           "format_table", "paired_difference", "pairwise", "policies", "policy_units", "pooled_ci",
           "pooled_difference", "protocol_table", "record", "record_command", "recorded_protocol",
           "scored_policies", "unit_weights", "weights_dir"]


def weights_dir() -> Path:
    return results_root() / "pusht" / "weights"


def unit_weights(cfg: ProtocolConfig, work_root: str | Path | None = None) -> dict[str, Path]:
    """The weight file of every unit of ``cfg.units`` ({unit name: policy.pt}), trained again in `work_root`
    (default the recorded study's work folder) and found identical to the record (`study_record.compare_recorded`).

    'all' stands for every unit of the recorded study but the shipped arms' own. A shipped unit is skipped (it is
    scored as its arm). Raises FileNotFoundError naming every unit that has no identical weights yet, with the
    command that trains them.
    """
    if not cfg.units:
        return {}
    rec = load_recorded()
    if rec is None:
        raise FileNotFoundError(f"no recorded study under {results_root() / 'pusht'}: units need its record")
    shipped = {w["unit"] for w in rec.get("weights", {}).values()}
    recorded = {u["name"]: f"{u['arm']}:{u['seed']}" for u in rec["units"]}  # name -> 'arm:seed'
    names = []
    for u in cfg.units:
        for n in (list(recorded) if u == "all" else [unit_name(*parse_unit(u))]):
            if n not in recorded:
                raise ValueError(f"unit {n!r} is not in the recorded study (it has {', '.join(recorded)})")
            if n not in shipped and n not in names:
                names.append(n)
    root = Path(work_root) if work_root is not None else study_root("full")
    same = {r["unit"]: r for r in compare_recorded(PushTStudyConfig(plan=tuple(recorded[n] for n in names)), root)}
    missing = [n for n in names if not (n in same and same[n]["state"] == "done" and same[n]["identical"])]
    if missing:
        raise FileNotFoundError(f"no weights identical to the record for {len(missing)} unit(s) in {root}: "
                                f"{', '.join(missing)}; train them again with `python -m bkediff_minimal pusht-study "
                                f"--profile full --units {','.join(recorded[n] for n in missing)}` (then check with "
                                "--compare-recorded)")
    return {n: root / n / "policy.pt" for n in names}


def policies(cfg: ProtocolConfig, work_root: str | Path | None = None) -> dict[str, Path]:
    """Every policy the protocol scores: {'<arm>': shipped weights} for ``cfg.arms``, then {'<arm>-s<seed>':
    weights trained again} for ``cfg.units`` (`unit_weights`)."""
    paths = {a: weights_dir() / f"{a}.pt" for a in cfg.arms}
    for a, p in paths.items():
        if not p.is_file():
            raise FileNotFoundError(f"no shipped weights for arm {a!r} at {p}")
    return {**paths, **unit_weights(cfg, work_root)}


def evaluate_protocol(cfg: ProtocolConfig, work_root: str | Path | None = None) -> dict:
    """Per (policy, convention): the per-episode max reward and success, keys ``'<policy>/<convention>/...'``, of
    every policy of `policies` (the shipped arms, then the units), each cached on its own
    (`protocol_rollouts.evaluate_policies`), and ``'wall_s'`` per (policy, convention)."""
    paths = policies(cfg, work_root)  # every weight file first: a missing one fails before any episode runs
    return evaluate_policies(cfg, paths)


def protocol_table(res: dict, cfg: ProtocolConfig) -> list[dict]:
    """Rows per scored policy (`scored_policies`: grouped by arm): score and success with bootstrap intervals under
    each convention."""
    rows = []
    for a in scored_policies(res, cfg):
        row = {"arm": a}
        for conv in cfg.conventions:
            row[f"score_{conv}"] = bootstrap_ci(res[f"{a}/{conv}/max_reward"])
            row[f"success_{conv}"] = bootstrap_ci(res[f"{a}/{conv}/success"].astype(float))
        rows.append(row)
    return rows


CONVENTION_NAMES = {"dp": "DP seeds (RandomState)", "gym": "gym-pusht reset(seed)"}


def _interval(s: dict, digits: int) -> str:
    return f"{s['mean']:.{digits}f} [{s['lo']:.{digits}f}, {s['hi']:.{digits}f}]"


def _markdown(head: list[str], body: list[list[str]]) -> str:
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
                     + ["| " + " | ".join(cells) + " |" for cells in body])


def format_table(rows: list[dict], conventions: Sequence[str]) -> str:
    """Markdown table of `protocol_table` rows."""
    head = ["policy"] + [f"{w}, {CONVENTION_NAMES[c]}" for c in conventions for w in ("score", "success")]
    return _markdown(head, [[r["arm"]] + [cell for c in conventions for cell in
                                          (_interval(r[f"score_{c}"], 3), _interval(r[f"success_{c}"], 2))]
                            for r in rows])


def pairwise(res: dict, cfg: ProtocolConfig, conv: str) -> list[dict]:
    """Paired score differences between every two arms under convention `conv`."""
    out = []
    for i, a in enumerate(cfg.arms):
        for b in cfg.arms[i + 1:]:
            d = paired_difference(res[f"{a}/{conv}/max_reward"], res[f"{b}/{conv}/max_reward"])
            out.append({"a": a, "b": b, "convention": conv, **d})
    return out


def policy_units(names: Sequence[str]) -> dict[str, dict]:
    """{policy name: {'arm', 'seed'}} for the policies the protocol scored: a shipped arm's name stands for the unit
    whose weights ship (`results/pusht/runs.json`'s 'weights'), a unit's name ('<arm>-s<seed>') for itself."""
    rec = load_recorded()
    if rec is None:
        raise FileNotFoundError(f"no recorded study under {results_root() / 'pusht'}: the arms' seeds need its record")
    by_name = {u["name"]: {"arm": u["arm"], "seed": int(u["seed"])} for u in rec["units"]}
    out = {}
    for n in names:
        if n in rec.get("weights", {}):
            out[n] = {"arm": n, "seed": int(rec["weights"][n]["seed"])}
        elif n in by_name:
            out[n] = by_name[n]
        else:
            raise ValueError(f"policy {n!r} is neither a shipped arm nor a unit of the recorded study")
    return out


def _arm_key(arm: str, cfg: ProtocolConfig) -> tuple:
    """Sort key of an arm: the shipped arms in ``cfg.arms`` order, then the others by alpha (the mixed arms)."""
    if arm in cfg.arms:
        return (0, cfg.arms.index(arm), 0.0, arm)
    return (1, 0, parse_arm(arm)["alpha"], arm)


def scored_policies(res: dict, cfg: ProtocolConfig) -> list[str]:
    """The policies `res` holds, grouped by arm (`_arm_key`): a shipped arm, then its other seeds in seed order."""
    conv0 = cfg.conventions[0]
    units = [k.split("/")[0] for k in res if k.endswith(f"/{conv0}/max_reward") and k.split("/")[0] not in cfg.arms]

    def key(name: str) -> tuple:
        if name in cfg.arms:
            return _arm_key(name, cfg), -1
        arm, _, seed = name.rpartition("-s")  # a unit's name is '<arm>-s<seed>'
        return _arm_key(arm, cfg), int(seed)

    return sorted(list(cfg.arms) + units, key=key)


def arm_seeds(res: dict, cfg: ProtocolConfig, units: dict[str, dict], conv: str, key: str = "max_reward"
              ) -> dict[str, np.ndarray]:
    """{arm: (seeds, episodes) array of `key`} under `conv`, every seed of the arm the protocol scored (rows in
    seed order); `units` is `policy_units`' map."""
    per: dict[str, list] = {}
    for name in scored_policies(res, cfg):
        u = units[name]
        per.setdefault(u["arm"], []).append((u["seed"], np.asarray(res[f"{name}/{conv}/{key}"], float)))
    return {a: np.stack([v for _, v in sorted(rows, key=lambda r: r[0])]) for a, rows in per.items()}


def arm_table(res: dict, cfg: ProtocolConfig, units: dict[str, dict]) -> list[dict]:
    """Rows per arm, pooled over every seed of it the protocol scored (`pooled_ci`), under each convention."""
    rows: dict[str, dict] = {}
    for conv in cfg.conventions:
        for what, key in (("score", "max_reward"), ("success", "success")):
            for a, m in arm_seeds(res, cfg, units, conv, key).items():
                row = rows.setdefault(a, {"arm": a, "seeds": sorted(u["seed"] for u in units.values()
                                                                     if u["arm"] == a)})
                row[f"{what}_{conv}"] = pooled_ci(m)
    return list(rows.values())


def alpha_family(rows: list[dict]) -> list[tuple[float, dict]]:
    """The colored-noise arms of `arm_table` rows as (alpha, row), by alpha: the loss alpha CM + (1 - alpha) MSE,
    colored-MSE at 0, the mixed arms, colored-CM at 1 (the -xi arm, another parameterization, is not one of them)."""
    family = []
    for r in rows:
        a = parse_arm(r["arm"])
        if a["noise"] == "colored" and a["prediction"] == "eta":
            family.append((a["alpha"], r))
    return sorted(family, key=lambda ar: ar[0])


def format_arm_table(rows: list[dict], conventions: Sequence[str]) -> str:
    """Markdown table of `arm_table` rows: pooled score with its interval and the per-seed means."""
    head = ["arm", "seeds"] + [f"{w}, {CONVENTION_NAMES[c]}" for c in conventions for w in ("score", "per seed")]
    def cells(r: dict, c: str) -> tuple[str, str]:
        s = r[f"score_{c}"]
        return _interval(s, 3), ", ".join(f"{x:.3f}" for x in s["seed_means"])

    return _markdown(head, [[r["arm"], ",".join(map(str, r["seeds"]))] + [x for c in conventions for x in cells(r, c)]
                            for r in rows])


def arm_pairs(res: dict, cfg: ProtocolConfig, units: dict[str, dict], conv: str, key: str = "max_reward"
              ) -> list[dict]:
    """Differences between every two of ``cfg.arms``, each pooled over its scored seeds (`pooled_difference`)."""
    m = arm_seeds(res, cfg, units, conv, key)
    out = []
    for i, a in enumerate(cfg.arms):
        for b in cfg.arms[i + 1:]:
            out.append({"a": a, "b": b, "convention": conv, "what": key, **pooled_difference(m[a], m[b])})
    return out


def record_command(cfg: ProtocolConfig, profile: str) -> str:
    """The command line that records `cfg` (``--units`` where they are not the profile's)."""
    units = "" if cfg.units == ProtocolConfig.for_profile(profile).units else \
        f" --units {','.join(cfg.units) if cfg.units else 'none'}"
    return f"python -m bkediff_minimal pusht-protocol --profile {profile}{units} --record"


def record(cfg: ProtocolConfig, profile: str = "full", work_root: str | Path | None = None) -> Path:
    """Run the protocol and write ``results/pusht_protocol/`` (runs.json: the per-policy table and pairs, the
    per-arm table and pairs pooled over seeds, every episode; provenance; canary). `work_root`: where the units
    were trained again (`unit_weights`)."""
    res = evaluate_protocol(cfg, work_root=work_root)
    out = results_root() / EXPERIMENT
    arrays = {k: np.asarray(v).tolist() for k, v in res.items() if isinstance(v, np.ndarray)}
    rows = protocol_table(res, cfg)
    pairs = [p for c in cfg.conventions for p in pairwise(res, cfg, c)]
    units = policy_units(scored_policies(res, cfg))
    pooled = [p for c in cfg.conventions for k in ("max_reward", "success") for p in arm_pairs(res, cfg, units, c, k)]
    atomic_write_text(out / "runs.json", json.dumps({"profile": profile, "config": json.loads(cfg.to_json()),
                                                     "table": rows, "pairs": pairs, "policies": units,
                                                     "arm_table": arm_table(res, cfg, units), "arm_pairs": pooled,
                                                     "episodes": arrays}, indent=1, default=float))
    exp = recorded_experiment(EXPERIMENT)
    write_provenance(EXPERIMENT, cfg, exp.produced_by, float(sum(res["wall_s"].values())),
                     inputs=exp.input_paths(repo_root()), profile=profile,
                     command=record_command(cfg, profile))
    record_canary(EXPERIMENT)
    return out


def recorded_protocol() -> dict | None:
    """The recorded protocol run, or None: runs.json with the arrays back as numpy (``'episodes'``), its config as
    a `ProtocolConfig` (``'cfg'``), the scored policies' units (``'policies'``, `policy_units`) and its standing."""
    p = results_root() / EXPERIMENT / "runs.json"
    if not p.exists():
        return None
    d = json.loads(p.read_text())
    d["episodes"] = {k: np.asarray(v) for k, v in d["episodes"].items()}
    d["cfg"] = ProtocolConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d["config"].items()
                                 if k != "__class__"})
    d["policies"] = d.get("policies") or policy_units(scored_policies(d["episodes"], d["cfg"]))
    d["standing"] = status(EXPERIMENT)
    return d
