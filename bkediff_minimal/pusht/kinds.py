"""The names a PushT policy's observation is declared by, without torch (the command line checks them first).

OBSERVATIONS: what a policy reads, 'state' (the 5 numbers) or 'image' (camera frames and the agent's position);
ENV_OBS_TYPE: the environment's ``obs_type`` that gives each (gym-pusht's names); ENCODERS: the image encoders of
`nets.vision`; `stack_history` makes a history (and a batch of histories) of either kind.
"""
from typing import Sequence

import numpy as np

OBSERVATIONS = ("state", "image")
ENV_OBS_TYPE = {"state": "state", "image": "pixels_agent_pos"}
ENCODERS = ("small-cnn", "resnet18")


def stack_history(observations: Sequence) -> np.ndarray | dict:
    """Stack observations along a new first axis: steps into a history (T, ...), or histories into a batch
    (B, T, ...); arrays as arrays, dicts (image observations) entry by entry."""
    first = observations[0]
    if isinstance(first, dict):
        return {k: np.stack([o[k] for o in observations]) for k in first}
    return np.stack(observations)
