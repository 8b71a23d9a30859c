"""Experiment plumbing shared by every chapter: profiles and configs, the artifact cache, progress bars."""
from .artifacts import (
    Checkpointer,
    cache_key,
    cached,
    load_state_dict,
    save_state_dict,
    source_hash,
)
from .config import PROFILES, ExperimentConfig, current_profile
from .progress import progress

__all__ = [
    "PROFILES",
    "ExperimentConfig",
    "current_profile",
    "Checkpointer",
    "cache_key",
    "cached",
    "load_state_dict",
    "save_state_dict",
    "source_hash",
    "progress",
]
