"""The two reference policies every PushT score is read against: the scripted expert (`pusht.expert`, through a
picklable factory for the evaluation's workers) and the uniformly random policy."""
from __future__ import annotations

import numpy as np

from .expert import PushTExpert


class RandomPolicy:
    """Baseline: a chunk of `k` target positions drawn uniformly in the workspace, seeded per episode."""

    def __init__(self, k: int = 8, low: float = 0.0, high: float = 512.0):
        if k < 1:
            raise ValueError(f"k={k} must be >= 1")
        self.k, self.low, self.high = int(k), float(low), float(high)
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs_history):
        return self.rng.uniform(self.low, self.high, size=(self.k, 2))


def expert_factory():
    """Picklable factory of the scripted expert (for `evaluate`)."""
    return PushTExpert()
