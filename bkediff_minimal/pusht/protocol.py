"""An evaluation protocol that holds across seed sets: many episodes, two seed conventions, bootstrap intervals.

Fifty episodes from one seed set, with an episode standard error, overstate how well close arms are separated: the
shipped colored-MSE policy scores 0.95 on Diffusion Policy's seeds 100000+ and noticeably less on the start states
gym-pusht's own ``reset(seed)`` draws for the same numbers. The protocol here scores every shipped policy of the
recorded study (`results/pusht/weights/`) on `n_episodes` episodes under both conventions (`env.SEED_CONVENTIONS`),
with a percentile-bootstrap confidence interval of the mean score, and compares arms *paired* over the same
episodes (the same start states and the same per-episode sampler seeds).

The recorded study's other units (its remaining seeds and mixed arms) shipped no weights, but training on one CPU is
deterministic: a unit trained again on the machine that recorded it with ``pusht-study --profile full --units
<arm>:<seed>`` reproduces the recorded one bit for bit (`study_record.compare_recorded` checks the training history,
the per-episode rewards and the residuals), so its weights are the recorded unit's. `units` names such units
(``'all'``: every unit of the recorded study that is not a shipped arm's); each is scored like a shipped policy once
it compares identical. Every (policy, convention) evaluation is cached on its own, keyed on the weight file, so
adding a unit scores only that unit.

A shipped policy is its arm's best seed in the study's own 50 episodes, so its score flatters the arm. The arm is
therefore also reported pooled over every seed of it the protocol scored (`arm_table`, `arm_pairs`), with a
two-level bootstrap (`pooled_ci`, `pooled_difference`): seeds and episodes are resampled, the episodes shared by
both arms of a difference.

``python -m bkediff_minimal pusht-protocol --profile full --record`` writes ``results/pusht_protocol/``.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Sequence

import numpy as np

from ..experiments.artifacts import atomic_write_text, cached
from ..experiments.canary import experiment as recorded_experiment, record as record_canary
from ..experiments.config import ExperimentConfig
from ..experiments.recorded import status, write_provenance
from ..paths import repo_root, results_root
from .env import SEED_CONVENTIONS
from .evaluate import EVAL_SEED_START, PushTEvalConfig, evaluate
from .policy import policy_factory
from .study import parse_sampler, parse_unit, study_root, unit_name

EXPERIMENT = "pusht_protocol"
SHIPPED_ARMS = ("white-mse", "colored-mse", "colored-cm-xi", "colored-cm")


def bootstrap_ci(values: Sequence[float], level: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Mean of `values` with a percentile-bootstrap interval (resampling episodes with replacement)."""
    v = np.asarray(values, float)
    if v.ndim != 1 or len(v) < 2 or not np.all(np.isfinite(v)):
        raise ValueError(f"values must be >= 2 finite numbers, got shape {v.shape}")
    if not 0.5 < level < 1.0:
        raise ValueError(f"level={level} must lie in (0.5, 1)")
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(int(n_boot), len(v)))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return {"mean": float(v.mean()), "lo": float(lo), "hi": float(hi), "n": int(len(v)), "level": level}


def paired_difference(a: Sequence[float], b: Sequence[float], **kw) -> dict:
    """Mean of a - b over the same episodes with its bootstrap interval; 'clear' when the interval excludes 0."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"paired scores need equal shapes, got {a.shape} and {b.shape}")
    ci = bootstrap_ci(a - b, **kw)
    return {**ci, "clear": bool(ci["lo"] > 0 or ci["hi"] < 0)}


def _two_level_means(mats: Sequence[np.ndarray], signs: Sequence[float], n_boot: int, seed: int) -> np.ndarray:
    """Bootstrap replicates of sum_k sign_k * (mean of mats[k] over seeds and episodes): each replicate resamples
    the episodes once (shared by every matrix, which keeps the pairing) and, per matrix, its seeds (rows)."""
    E = mats[0].shape[1]
    rng = np.random.default_rng(seed)
    ep = rng.integers(0, E, size=(int(n_boot), E))  # drawn first: with one seed this is `bootstrap_ci`'s draw
    ce = np.bincount((ep + E * np.arange(int(n_boot))[:, None]).ravel(), minlength=int(n_boot) * E)
    ce = ce.reshape(int(n_boot), E).astype(float)  # how often each episode is drawn, per replicate
    out = np.zeros(int(n_boot))
    for m, sgn in zip(mats, signs):
        S = m.shape[0]
        sd = rng.integers(0, S, size=(int(n_boot), S))
        cs = np.bincount((sd + S * np.arange(int(n_boot))[:, None]).ravel(), minlength=int(n_boot) * S)
        cs = cs.reshape(int(n_boot), S).astype(float)
        out += sgn * np.einsum("bs,se,be->b", cs, m, ce) / (S * E)
    return out


def _seed_matrix(scores, what: str) -> np.ndarray:
    m = np.asarray(scores, float)
    if m.ndim == 1:
        m = m[None, :]
    if m.ndim != 2 or m.shape[1] < 2 or not np.all(np.isfinite(m)):
        raise ValueError(f"{what} must be a (seeds, episodes) array of finite numbers with >= 2 episodes, "
                         f"got shape {m.shape}")
    return m


def pooled_ci(scores, level: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Mean of an arm's scores pooled over its training seeds, with a two-level percentile-bootstrap interval.

    `scores` is (seeds, episodes): one row per training seed, every row on the same episodes. Each replicate
    resamples the seeds with replacement and, independently, the episodes, so the interval carries the seed-to-seed
    spread as well as the episode noise (a hierarchical bootstrap). With one seed it is `bootstrap_ci`'s interval;
    with a few seeds the seed level is coarse (three seeds have ten distinct resamples) and tends to be narrow, so
    the per-seed means are returned beside it (``seed_means``).
    """
    m = _seed_matrix(scores, "scores")
    if not 0.5 < level < 1.0:
        raise ValueError(f"level={level} must lie in (0.5, 1)")
    reps = _two_level_means([m], [1.0], n_boot, seed)
    lo, hi = np.quantile(reps, [(1 - level) / 2, (1 + level) / 2])
    return {"mean": float(m.mean()), "lo": float(lo), "hi": float(hi), "n": int(m.shape[1]),
            "n_seeds": int(m.shape[0]), "seed_means": [float(x) for x in m.mean(axis=1)], "level": level}


def pooled_difference(a, b, level: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Arm a minus arm b, each pooled over its seeds ((seeds, episodes) arrays on the same episodes), with the
    two-level bootstrap of `pooled_ci`: the episodes are resampled once for both arms (paired), each arm's seeds
    on their own. 'clear' when the interval excludes 0."""
    a, b = _seed_matrix(a, "a"), _seed_matrix(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"paired scores need the same episodes, got {a.shape[1]} and {b.shape[1]}")
    if not 0.5 < level < 1.0:
        raise ValueError(f"level={level} must lie in (0.5, 1)")
    reps = _two_level_means([a, b], [1.0, -1.0], n_boot, seed)
    lo, hi = np.quantile(reps, [(1 - level) / 2, (1 + level) / 2])
    return {"mean": float(a.mean() - b.mean()), "lo": float(lo), "hi": float(hi), "n": int(a.shape[1]),
            "n_seeds_a": int(a.shape[0]), "n_seeds_b": int(b.shape[0]), "level": level,
            "clear": bool(lo > 0 or hi < 0)}


@dataclass(frozen=True)
class ProtocolConfig(ExperimentConfig):
    """Which shipped policies, how many episodes, which seed conventions and sampler."""

    arms: tuple = SHIPPED_ARMS
    units: tuple = ()  # other units of the recorded study ('arm:seed', or 'all'), from weights trained again
    n_episodes: int = 200
    max_steps: int = 300
    conventions: tuple = SEED_CONVENTIONS
    sampler: str = "ddim10-eta1"
    seed_start: int = EVAL_SEED_START
    n_workers: int = 2
    batch_size: int = 50
    SIZES: ClassVar[dict] = {"ci": dict(arms=("white-mse", "colored-cm"), n_episodes=4, max_steps=24, n_workers=1,
                                        batch_size=4),
                             "book": {}, "full": dict(units=("all",)), "paper": dict(n_episodes=500, units=("all",))}

    def __post_init__(self):
        object.__setattr__(self, "arms", tuple(self.arms))
        object.__setattr__(self, "conventions", tuple(self.conventions))
        object.__setattr__(self, "units", tuple(self.units))
        for u in self.units:
            if u != "all":
                parse_unit(u)
        if not self.arms or any(a not in SHIPPED_ARMS for a in self.arms):
            raise ValueError(f"arms={self.arms!r}; expected shipped arms among {SHIPPED_ARMS}")
        if not self.conventions or any(c not in SEED_CONVENTIONS for c in self.conventions):
            raise ValueError(f"conventions={self.conventions!r}; expected among {SEED_CONVENTIONS}")
        if not 2 <= int(self.n_episodes) <= 100_000:
            raise ValueError(f"n_episodes={self.n_episodes} must lie in [2, 100000]")
        parse_sampler(self.sampler)


def weights_dir() -> Path:
    return results_root() / "pusht" / "weights"


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def unit_weights(cfg: ProtocolConfig, work_root: str | Path | None = None) -> dict[str, Path]:
    """The weight file of every unit of ``cfg.units`` ({unit name: policy.pt}), trained again in `work_root`
    (default the recorded study's work folder) and found identical to the record (`study_record.compare_recorded`).

    'all' stands for every unit of the recorded study but the shipped arms' own. A shipped unit is skipped (it is
    scored as its arm). Raises FileNotFoundError naming every unit that has no identical weights yet, with the
    command that trains them.
    """
    if not cfg.units:
        return {}
    from .study_plan import PushTStudyConfig
    from .study_record import compare_recorded, load_recorded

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


def evaluate_protocol(cfg: ProtocolConfig, show_progress: bool = False, work_root: str | Path | None = None) -> dict:
    """Per (policy, convention): the per-episode max reward and success, keys ``'<policy>/<convention>/...'``
    (`policies`: the shipped arms, then the units); each cached on its own (the episodes, sampler and the weight
    file's hash), and ``'wall_s'`` per (policy, convention)."""
    sp = parse_sampler(cfg.sampler)
    common = {k: v for k, v in json.loads(cfg.to_json()).items() if k not in ("arms", "units", "conventions")}
    out: dict = {"wall_s": {}}
    paths = policies(cfg, work_root)  # every weight file first: a missing one fails before any episode runs
    for conv in cfg.conventions:
        ecfg = PushTEvalConfig(n_episodes=cfg.n_episodes, max_steps=cfg.max_steps, seed_start=cfg.seed_start,
                               n_workers=cfg.n_workers, seed_convention=conv, batch_size=cfg.batch_size)
        for name, path in paths.items():
            def compute(work: Path, name=name, path=path, ecfg=ecfg, conv=conv) -> dict:
                r = evaluate(policy_factory(path, sp["sampler"], sp["num_inference_steps"], sp["ddim_eta"]),
                             ecfg, desc=f"{name} ({conv} seeds)")
                return {"max_reward": np.asarray(r["max_reward"], float), "success": np.asarray(r["success"], bool),
                        "wall_s": r["wall_s"]}

            r = cached(EXPERIMENT, {"protocol": common, "convention": conv, "weights": _sha(path)}, compute,
                       inputs=[path])
            out[f"{name}/{conv}/max_reward"] = np.asarray(r["max_reward"], float)
            out[f"{name}/{conv}/success"] = np.asarray(r["success"], bool)
            out["wall_s"][f"{name}/{conv}"] = float(r["wall_s"])
    return out


def protocol_table(res: dict, cfg: ProtocolConfig) -> list[dict]:
    """Rows per scored policy (the arms, then the units `res` holds): score and success with bootstrap intervals
    under each convention."""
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
    from .study_record import load_recorded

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


def scored_policies(res: dict, cfg: ProtocolConfig) -> list[str]:
    """The policies `res` holds, the arms first."""
    conv0 = cfg.conventions[0]
    return list(cfg.arms) + [k.split("/")[0] for k in res if k.endswith(f"/{conv0}/max_reward")
                             and k.split("/")[0] not in cfg.arms]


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
    """The recorded protocol run (runs.json with arrays back as numpy, and its standing), or None."""
    p = results_root() / EXPERIMENT / "runs.json"
    if not p.exists():
        return None
    d = json.loads(p.read_text())
    d["episodes"] = {k: np.asarray(v) for k, v in d["episodes"].items()}
    d["standing"] = status(EXPERIMENT)
    return d
