"""gym-pusht 0.1.8's own environment (``gym_pusht/PushT-v0``) behind the calls the evaluator makes of `PushTEnv`.

A policy trained here can be scored in the reference package itself: ``pusht-policy-eval --env gym-pusht`` (or
``PushTEvalConfig(env="gym-pusht")``) steps ``gymnasium.make("gym_pusht/PushT-v0", obs_type=...)`` with its 300-step
time limit, ``obs_type="pixels_agent_pos"`` for image policies and ``"state"`` for state policies. Start states:
``seed_convention="gym"`` is gym-pusht's own ``reset(seed=s)``; ``"dp"`` (Diffusion Policy's legacy draw,
`env.sample_initial_state`) is passed as ``options={"reset_to_state": ...}``, which gym-pusht places with the same
legacy setter as the project's environment. Coverage is gym-pusht's own (``_get_coverage``).
"""
from __future__ import annotations

import warnings

import numpy as np

with warnings.catch_warnings():  # gym-pusht's imports warn about pygame's and gymnasium's deprecations
    warnings.simplefilter("ignore")
    import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0)
    import gymnasium as gym

from .starts import sample_initial_state

ENV_ID = "gym_pusht/PushT-v0"


class GymPushTEnv:
    """``gym_pusht/PushT-v0`` with `PushTEnv`'s reset options, ``state()`` and ``info["coverage"]``."""

    def __init__(self, obs_type: str = "state"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.env = gym.make(ENV_ID, obs_type=obs_type, render_mode="rgb_array")
        self.obs_type = obs_type

    def reset(self, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        if options.pop("exact", False):
            raise ValueError("gym-pusht places a state only with its legacy setter; exact placement is the project's "
                             "environment's (env='project')")
        state = options.get("reset_to_state")
        convention = options.get("seed_convention", "dp")
        if state is None and convention == "gym":
            return self.env.reset(seed=seed)
        if state is None:
            state = sample_initial_state(int(seed), "dp")
        return self.env.reset(options={"reset_to_state": np.asarray(state, dtype=float)})

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action, dtype=float))
        info["coverage"] = float(self.env.unwrapped._get_coverage())
        return obs, float(reward), bool(terminated), bool(truncated), info

    def state(self) -> np.ndarray:
        """[agent_x, agent_y, block_x, block_y, block_angle mod 2 pi], as `PushTEnv.state`."""
        u = self.env.unwrapped
        return np.array([*u.agent.position, *u.block.position, u.block.angle % (2 * np.pi)], dtype=float)

    def close(self) -> None:
        self.env.close()
