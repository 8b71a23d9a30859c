"""The plan of the PushT study: which (arm, seed) units, how each is trained and evaluated (`PushTStudyConfig`), the
unit and sampler names, and where the units' folders live. Loads without torch (the study's status command and
the readers of the recorded study need only the plan).
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

from ..experiments.config import ExperimentConfig
from ..paths import artifact_root
from .arms import (
    ARMS,
    COLORED_CM,
    COLORED_CM_XI,
    COLORED_MSE,
    HEADLINE,
    MIXED,
    WHITE_MSE,
    parse_arm,
    units,
)
from .train import PolicyTrainConfig

if TYPE_CHECKING:
    from .train import PolicyTrainConfig

EXPERIMENT = "pusht"
# Priority order: the comparisons the claims need first, so an interrupted study has the most informative units.
FULL_PLAN = units(
    (WHITE_MSE, 0), (COLORED_CM, 0), (COLORED_CM_XI, 0), (COLORED_MSE, 0), (MIXED[0.5], 0),
    (WHITE_MSE, 1), (COLORED_CM, 1), (MIXED[0.15], 0), (MIXED[0.25], 0), (MIXED[0.75], 0),
    (MIXED[0.85], 0), (WHITE_MSE, 2), (COLORED_CM, 2), (COLORED_CM_XI, 1), (COLORED_CM_XI, 2),
)
PAPER_PLAN = units(*((a, s) for s in range(5)  # every arm, the paper's five seeds
                     for a in (WHITE_MSE, COLORED_CM, COLORED_CM_XI, COLORED_MSE, *MIXED.values())))
# The vision study (image observations, the paper's setting): the arms the claims compare, three seeds for the
# headline pair, at a size two cores finish (PolicyTrainConfig.IMAGE_SIZES['full']).
VISION_PLAN = units((WHITE_MSE, 0), (COLORED_CM, 0), (COLORED_CM_XI, 0), (COLORED_MSE, 0), (MIXED[0.5], 0),
                    (WHITE_MSE, 1), (COLORED_CM, 1), (WHITE_MSE, 2), (COLORED_CM, 2))
HEADLINE_PLAN = units(*((ARMS[a], 0) for a in HEADLINE))  # the ci and book studies: the paper's pair, one seed
EXPERIMENTS = {"state": EXPERIMENT, "image": "pusht_vision"}  # the recorded study of each observation kind
SAMPLER_RE = re.compile(r"^(ddpm|ddim)(\d+)(?:-eta([0-9.]+))?$")


def parse_sampler(name: str) -> dict:
    """``'ddpm100'`` / ``'ddim10'`` / ``'ddim10-eta1'`` -> dict(sampler, num_inference_steps, ddim_eta)."""
    m = SAMPLER_RE.match(str(name))
    if not m:
        raise ValueError(f"sampler={name!r} is not 'ddpm<steps>', 'ddim<steps>' or 'ddim<steps>-eta<eta>' "
                         "(e.g. 'ddpm100', 'ddim10', 'ddim10-eta1')")
    kind, n, eta = m.group(1), int(m.group(2)), float(m.group(3) or 0.0)
    if kind == "ddpm" and eta:
        raise ValueError(f"sampler={name!r}: eta applies to ddim only")
    if not 0.0 <= eta <= 1.0:
        raise ValueError(f"sampler={name!r}: eta must lie in [0, 1]")
    return dict(sampler=kind, num_inference_steps=n, ddim_eta=eta)


def parse_unit(unit: str) -> tuple[str, int]:
    """``'colored-cm:1'`` -> ('colored-cm', 1)."""
    arm, _, seed = str(unit).partition(":")
    if not seed.isdigit():
        raise ValueError(f"unit={unit!r} is not '<arm>:<seed>' (e.g. 'colored-cm:0')")
    parse_arm(arm)
    return arm, int(seed)


@dataclass(frozen=True)
class PushTStudyConfig(ExperimentConfig):
    """Which arms and seeds, how each is trained (`train_profile` of `PolicyTrainConfig`) and evaluated.

    ``full`` is the recorded study (3 seeds of white-MSE and colored-CM, the others 1 seed, 2.4M samples each);
    ``book`` the live run of the book (white-MSE and colored-CM, 1 seed, a few minutes each, residuals with two
    probes); ``ci`` code paths
    only; ``paper`` every arm with 5 seeds at the paper's network size (a GPU's work).
    """

    plan: tuple = FULL_PLAN
    train_profile: str = "full"
    n_episodes: int = 50
    max_steps: int = 400
    score_steps: int = 300
    samplers: tuple = ("ddim10-eta1", "ddim10")  # the first is the headline (and the diagnosed one)
    residual_steps: tuple = (10, 50)
    residual_probes: int = 4
    residual_seed: int = 0
    eval_batch_size: int = 1  # episodes stepped in lockstep, and their residuals batched (1: one by one, as recorded)
    obs: str = "state"  # what the policies observe ('state' or 'image': the vision study, IMAGE_SIZES)
    SIZES: ClassVar[dict] = {
        "ci": dict(plan=HEADLINE_PLAN, train_profile="ci", n_episodes=2, max_steps=24,
                   score_steps=16, samplers=("ddim3-eta1", "ddim3"), residual_steps=(10,), residual_probes=1),
        # two Hutchinson probes, not four: 41% less diagnostic time (docs/DESIGN.md, "PushT")
        "book": dict(plan=HEADLINE_PLAN, train_profile="book", eval_batch_size=50,
                     residual_probes=2),
        "full": {},
        "paper": dict(plan=PAPER_PLAN, train_profile="paper", samplers=("ddpm100", "ddim10")),
    }
    IMAGE_SIZES: ClassVar[dict] = {
        "ci": dict(SIZES["ci"], obs="image"),
        "book": dict(SIZES["book"], obs="image"),
        # lockstep batches of 50 episodes (a frame history costs an encoder call per chunk), two residual probes
        "full": dict(obs="image", plan=VISION_PLAN, eval_batch_size=50, residual_probes=2),
        "paper": dict(SIZES["paper"], obs="image"),
    }

    @classmethod
    def sizes(cls, profile: str, overrides: dict) -> dict:
        return cls.IMAGE_SIZES[profile] if overrides.get("obs") == "image" else cls.SIZES[profile]

    def to_json(self) -> str:
        d = self.to_dict()
        if d["obs"] == "state":  # the recorded state study's config predates the field
            del d["obs"]
        return json.dumps(d, sort_keys=True, default=str)

    @property
    def experiment(self) -> str:
        """The recorded experiment of this study, 'pusht' (state observations) or 'pusht_vision' (images)."""
        return EXPERIMENTS[self.obs]

    def __post_init__(self):
        object.__setattr__(self, "plan", tuple(self.plan))
        object.__setattr__(self, "samplers", tuple(self.samplers))
        object.__setattr__(self, "residual_steps", tuple(int(s) for s in self.residual_steps))
        for u in self.plan:
            parse_unit(u)
        if not self.samplers:
            raise ValueError("samplers must name at least one sampler, e.g. ('ddim10-eta1',)")
        for s in self.samplers:
            parse_sampler(s)
        if not 1 <= self.score_steps <= self.max_steps:
            raise ValueError(f"score_steps must lie in [1, max_steps={self.max_steps}], got {self.score_steps}")
        if self.obs not in EXPERIMENTS:
            raise ValueError(f"obs must be one of {tuple(EXPERIMENTS)}, got {self.obs!r}")
        if self.n_episodes < 1 or self.residual_probes < 0:
            raise ValueError(f"need n_episodes >= 1 and residual_probes >= 0, got {self.n_episodes}, "
                             f"{self.residual_probes}")

    @property
    def arms(self) -> list[str]:
        """The arms of the plan, in plan order."""
        return list(dict.fromkeys(parse_unit(u)[0] for u in self.plan))

    def train_config(self, arm: str, seed: int) -> PolicyTrainConfig:
        """The training config of unit (arm, seed): `train_profile`'s `PolicyTrainConfig`."""
        image = {"obs": "image"} if self.obs == "image" else {}
        return PolicyTrainConfig.for_profile(self.train_profile, arm=arm, seed=seed, **image)


def study_root(profile: str, obs: str = "state") -> Path:
    """The study's work folder of `profile` in the artifact cache (one folder per unit); the vision study's
    (``obs='image'``) is ``pusht_vision/<profile>``."""
    return artifact_root() / ("pusht_study" if obs == "state" else "pusht_vision") / profile


def unit_name(arm: str, seed: int) -> str:
    """The folder name of unit (arm, seed): ``'<arm>-s<seed>'``."""
    return f"{arm}-s{seed}"
