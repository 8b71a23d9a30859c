"""Start states of PushT episodes, by seed, in the two conventions in use (`env.PushTEnv.reset`).

* ``'dp'``: Diffusion Policy's legacy draw, a ``np.random.RandomState(seed)`` drawing the agent (randint(50, 450)
  x 2), the block (randint(100, 400) x 2) and the angle ``randn() * 2 pi - pi`` (sic: a normal draw);
* ``'gym'``: gym-pusht's own ``reset(seed=seed)`` (gymnasium's seeded ``np_random``), the protocol LeRobot evaluates
  with.

Both environments, the project's (`env`) and gym-pusht's (`gym_env`), start from these.
"""
from __future__ import annotations

import numpy as np

SEED_CONVENTIONS = ("dp", "gym")


def sample_initial_state_gym(seed: int) -> np.ndarray:
    """gym-pusht's own start state of ``reset(seed=seed)``: gymnasium seeds ``np_random`` as
    ``Generator(PCG64(SeedSequence(seed)))`` and gym-pusht draws integers in [50, 450) x [50, 450) for the agent,
    [100, 400) x [100, 400) for the block and an angle uniform in [-pi, pi) (the protocol LeRobot evaluates with)."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed))))
    return np.array([rng.integers(50, 450), rng.integers(50, 450), rng.integers(100, 400), rng.integers(100, 400),
                     rng.uniform(-np.pi, np.pi)], dtype=float)


def sample_initial_state(seed: int, convention: str = "dp") -> np.ndarray:
    """Start state of seed `seed`: Diffusion Policy's legacy convention (``'dp'``, see the module docstring) or
    gym-pusht's own ``reset(seed)`` (``'gym'``, `sample_initial_state_gym`)."""
    if convention == "gym":
        return sample_initial_state_gym(seed)
    if convention != "dp":
        raise ValueError(f"seed_convention={convention!r}; expected one of {SEED_CONVENTIONS}")
    rs = np.random.RandomState(seed=seed)
    return np.array([
        rs.randint(50, 450), rs.randint(50, 450),
        rs.randint(100, 400), rs.randint(100, 400),
        rs.randn() * 2 * np.pi - np.pi,
    ], dtype=float)
