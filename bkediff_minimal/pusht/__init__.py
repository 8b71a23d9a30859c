"""PushT, the standard benchmark of Diffusion Policy: environment, rendering, scripted expert, dataset, evaluator."""
from .env import PushTEnv, PushTSim, sample_initial_state
from .geometry import GOAL_POSE, SUCCESS_THRESHOLD, coverage, keypoints

__all__ = ["PushTEnv", "PushTSim", "sample_initial_state", "GOAL_POSE", "SUCCESS_THRESHOLD", "coverage",
           "keypoints"]
