"""The configuration of one PushT policy training run (`PolicyTrainConfig`): the arm, the recipe (optimizer,
schedule, EMA, batch, steps) and the policy's own fields (`PolicySpec`'s, passed on by `policy_spec`), sized per
profile. `train.train_policy` runs it. Loads without torch.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import ClassVar

from ..errors import check_int, check_number
from ..experiments.config import ExperimentConfig
from .arms import BASELINE, parse_arm
from .spec import PolicySpec

# The policy's fields a training run sets, taken from `PolicySpec` (names, types, defaults): the arm decides the noise
# and the prediction, and `policy_spec` writes meta. Fields the recorded configs predate enter a config's JSON (its
# cache key and recorded form) only when set away from their default, so recorded configs keep their keys.
SPEC_FIELDS = tuple(f.name for f in dataclasses.fields(PolicySpec) if f.name not in ("noise", "prediction", "meta"))
SPEC_FIELDS_SINCE_RECORDS = ("nu", "ddim_eta", "clip_sample", "obs", "encoder", "image_size", "crop_size",
                             "feature_dim")
_SpecFields = dataclasses.make_dataclass(
    "_SpecFields", [(f.name, f.type, dataclasses.field(default=f.default)) for f in dataclasses.fields(PolicySpec)
                    if f.name in SPEC_FIELDS], frozen=True)


@dataclass(frozen=True)
class PolicyTrainConfig(ExperimentConfig, _SpecFields):
    """One training run of a PushT diffusion policy (fields side by side per profile: `PolicyTrainConfig.table()`).

    Sizes: ``ci`` a 70k-parameter net for a few steps on 4 demonstrations (code paths only); ``book`` a
    0.27M-parameter net (down_dims 16-32-64) for 6,500 steps of batch 128 (832k samples, about 6 minutes of one
    core: of the widths and batch sizes `benchmarks/pusht_live_recipe.py` compares at that budget it scores best,
    docs/decisions/0001-pusht-recipe.md); ``full`` the 1.0M-parameter net (down_dims 32-64-128) for 9,400 steps
    of batch 256 = 2.4M samples (Diffusion Policy's state recipe, ~100 epochs of 200 demonstrations), recorded
    once (docs/DESIGN.md, "Recorded runs"); ``paper`` an ~8M-parameter net (P15) with the paper's lr 1e-4 and batch
    256 for 50k steps (the paper gives no step count). The learning rate of ``book`` and ``full`` is 1e-3, not
    Diffusion Policy's 1e-4: the recipe sweep (`benchmarks/pusht_recipe_sweep.py`,
    docs/decisions/0001-pusht-recipe.md) found it better at every budget up to 1.2M samples for both the white-MSE
    and the xi-parameterized colored-CM arm.

    The policy's fields (horizons, noise length scale / variance / nu, network sizes, schedule length, sampler,
    DDIM eta, clipping) are `PolicySpec`'s own (`SPEC_FIELDS`, same names and defaults), passed on by `policy_spec`.
    """

    arm: str = BASELINE
    alpha: float = 0.5  # mixed arms without an alpha suffix
    seed: int = 0
    dataset: str = ""  # path of a demonstration .npz; '' = the shipped one (pusht.dataset.DEFAULT_PATH)
    n_demos: int = 0  # training episodes (0 = all not held out)
    n_val_episodes: int = 10  # held-out episodes for the validation loss (fixed split, independent of seed)
    n_val_windows: int = 1024  # validation pairs (a fixed subsample of the held-out windows)
    split_seed: int = 0
    batch_size: int = 256
    steps: int = 1600
    lr: float = 1e-3  # not DP's 1e-4: at <= 2.4M samples 1e-3 trains faster (docs/decisions/0001-pusht-recipe.md)
    weight_decay: float = 1e-6
    warmup_steps: int = 100
    ema_power: float = 0.75
    ema_max: float = 0.9999
    checkpoint_every: int = 200
    SIZES: ClassVar[dict] = {
        "ci": dict(down_dims=(16, 32), diffusion_step_embed_dim=16, batch_size=32, steps=6, warmup_steps=2,
                   n_demos=4, n_val_episodes=2, n_val_windows=64, checkpoint_every=3, sampler="ddim",
                   num_inference_steps=5),
        # six minutes of one core: the smaller net's 1.8x samples per second and more, smaller steps beat the 1.0M net
        "book": dict(down_dims=(16, 32, 64), diffusion_step_embed_dim=16, batch_size=128, steps=6500),
        "full": dict(steps=9400, warmup_steps=500),
        "paper": dict(down_dims=(88, 176, 352), diffusion_step_embed_dim=128, steps=50_000, warmup_steps=500,
                      lr=1e-4),
    }
    # An image policy's sizes (``obs='image'``): a frame costs the encoder several times what the U-Net costs
    # (benchmarks/vision_throughput.py), so on 2 cores the U-Net is the book's and the budget 832k samples
    # (``full``, the recorded vision study: about 50 minutes of one core); ``book`` trains a few minutes in a
    # chapter; ``paper`` is the paper's setup P15 (ResNet-18, ~8M-parameter U-Net, lr 1e-4) for a GPU.
    IMAGE_SIZES: ClassVar[dict] = {
        "ci": dict(SIZES["ci"], obs="image"),
        "book": dict(obs="image", down_dims=(16, 32, 64), diffusion_step_embed_dim=16, batch_size=64, steps=600,
                     n_demos=40),
        "full": dict(obs="image", down_dims=(16, 32, 64), diffusion_step_embed_dim=16, batch_size=128, steps=6500),
        "paper": dict(obs="image", encoder="resnet18", down_dims=(88, 176, 352), diffusion_step_embed_dim=128,
                      batch_size=64, steps=100_000, warmup_steps=500, lr=1e-4),
    }

    @classmethod
    def sizes(cls, profile: str, overrides: dict) -> dict:
        return cls.IMAGE_SIZES[profile] if overrides.get("obs") == "image" else cls.SIZES[profile]

    def __post_init__(self):
        object.__setattr__(self, "down_dims", tuple(int(d) for d in self.down_dims))
        parse_arm(self.arm, self.alpha)  # validates
        checks = [("batch_size", self.batch_size, 1), ("steps", self.steps, 1), ("warmup_steps", self.warmup_steps, 0),
                  ("checkpoint_every", self.checkpoint_every, 1), ("n_val_episodes", self.n_val_episodes, 1),
                  ("n_val_windows", self.n_val_windows, 1), ("n_demos", self.n_demos, 0)]
        for name, v, lo in checks:
            check_int(name, v, lo)
        check_number("lr", self.lr, 0.0, lo_open=True)
        check_number("weight_decay", self.weight_decay, 0.0)
        check_number("ema_power", self.ema_power, 0.0, lo_open=True)
        check_number("ema_max", self.ema_max, 0.0, 1.0, hi_open=True)

    @property
    def arm_spec(self) -> dict:
        return parse_arm(self.arm, self.alpha)

    def to_json(self) -> str:
        d = self.to_dict()
        for name in SPEC_FIELDS_SINCE_RECORDS:  # recorded configs predate these: written only when set
            if d[name] == _SPEC_DEFAULTS[name]:
                del d[name]
        return json.dumps(d, sort_keys=True, default=str)

    def policy_spec(self) -> PolicySpec:
        """The spec of the policy this run trains: its `SPEC_FIELDS`, the arm's noise and prediction, and the
        training config itself as meta."""
        arm = self.arm_spec
        return PolicySpec(**{name: getattr(self, name) for name in SPEC_FIELDS}, noise=arm["noise"],
                          prediction=arm["prediction"], meta={"train_config": json.loads(self.to_json())})


_SPEC_DEFAULTS = {f.name: f.default for f in dataclasses.fields(PolicySpec)}
