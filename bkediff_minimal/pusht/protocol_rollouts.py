"""The evaluation protocol's episodes: which policies it scores, and each one's per-episode rewards under each seed
convention, evaluated once and cached per (policy, convention).

`ProtocolConfig` names the shipped arms, the other units of the recorded study to score from weights trained again,
how many episodes, which seed conventions (`env.SEED_CONVENTIONS`) and which sampler. `evaluate_policies` runs the
episodes of given weight files; each (policy, convention) evaluation is cached on its own, keyed on the weight
file's hash, so adding a unit scores only that unit. Which weight files (`pusht.protocol.policies`), and the
statistics and tables over the episodes, live in `pusht.protocol`, apart from this module: the cache key covers this
module's import closure, so changing how the episodes are found or summarised keeps the cached episodes.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..experiments.artifacts import cached
from ..experiments.config import ExperimentConfig
from .arms import HEADLINE, SHIPPED_ARMS
from .env import SEED_CONVENTIONS
from .evaluate import EVAL_SEED_START, PushTEvalConfig, evaluate
from .policy import policy_factory
from .study_plan import parse_sampler, parse_unit

EXPERIMENT = "pusht_protocol"  #: the recorded experiment (results folder) of the protocol study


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
    SIZES: ClassVar[dict] = {"ci": dict(arms=HEADLINE, n_episodes=4, max_steps=24, n_workers=1,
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


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def evaluate_policies(cfg: ProtocolConfig, paths: dict[str, Path]) -> dict:
    """Per (policy, convention): the per-episode max reward and success of every policy of `paths` ({name: weight
    file}), keys ``'<policy>/<convention>/...'``, each cached on its own (the episodes, sampler and the weight file's
    hash), and ``'wall_s'`` per (policy, convention)."""
    sp = parse_sampler(cfg.sampler)
    common = {k: v for k, v in json.loads(cfg.to_json()).items() if k not in ("arms", "units", "conventions")}
    out: dict = {"wall_s": {}}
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
