"""The camera frames of the demonstrations: what an image policy trains on, rendered once into the artifact cache.

The shipped dataset holds states and actions (1 MB); its frames (96 x 96 x 3 uint8, one per step: 27.6 kB each,
about 0.7 GB for the 26k steps) are too large to commit. They are rendered at first use by replaying each episode
in the environment, from the start state of its seed (as the expert played it) through its recorded actions, and
taking the camera's frame (`pusht.camera`, gym-pusht's) before each action, so a frame shows the contact points
of the step that led to it, exactly as gym-pusht's environment would have shown it. The replayed states must match
the recorded ones (within the dataset's `REGENERATION_ATOL`), else the frames are of another episode and the
rendering stops with the episode and the difference.

The frames are stored as one ``frames.npy`` in the cache entry, keyed on the dataset's arrays and the rendering
code, and read memory-mapped: training gathers the frames of each batch's windows from it (`observations.WindowFrames`).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..experiments.artifacts import cached
from ..experiments.progress import progress
from .camera import FRAME_SIZE
from .dataset import REGENERATION_ATOL, fingerprint, load
from .env import PushTEnv


def replay_frames(data: dict, episodes=None, size: int = FRAME_SIZE, show_progress: bool = True) -> np.ndarray:
    """Frames (N, size, size, 3) uint8 of the demonstration buffer `data` (or of its `episodes` only), one per
    recorded state, by replaying each episode from its seed's start state; raises ValueError when a replayed state
    leaves the recorded one by more than `REGENERATION_ATOL`."""
    ends = np.asarray(data["episode_ends"])
    starts = np.concatenate([[0], ends[:-1]])
    seeds = np.asarray(data["seeds"])
    episodes = range(len(ends)) if episodes is None else episodes
    out = []
    env = PushTEnv(obs_type="pixels", observation_size=size)
    eps = list(episodes)
    for e in (progress(eps, desc="rendering demonstration frames") if show_progress else eps):
        lo, hi = int(starts[e]), int(ends[e])
        obs, _ = env.reset(seed=int(seeds[e]))
        frames = np.empty((hi - lo, size, size, 3), dtype=np.uint8)
        for k in range(lo, hi):
            gap = float(np.max(np.abs(_wrapped(env.state()) - _wrapped(data["states"][k]))))
            if gap > REGENERATION_ATOL:
                raise ValueError(f"episode {e} (seed {int(seeds[e])}) replays to another state at step {k - lo}: "
                                 f"{gap:.3g} px from the recorded one (tolerance {REGENERATION_ATOL:g}); the frames "
                                 "would show another episode")
            frames[k - lo] = obs
            obs, *_ = env.step(data["actions"][k])
        out.append(frames)
    return np.concatenate(out)


def _wrapped(state) -> np.ndarray:
    s = np.array(state, dtype=float)
    s[4] = np.angle(np.exp(1j * s[4]))  # the angle on the circle: 0 and 2 pi are the same state
    return s


def demonstration_frames(data: dict | None = None, show_progress: bool = True) -> np.ndarray:
    """The frames of the whole demonstration buffer (default: the shipped dataset), rendered once into the artifact
    cache and returned memory-mapped, (N, 96, 96, 3) uint8."""
    data = load() if data is None else data
    if "frames" in data:  # a replay buffer that brings its own frames (Diffusion Policy's zarr)
        return np.asarray(data["frames"])

    def compute(work: Path) -> dict:
        t0 = time.perf_counter()
        frames = replay_frames(data, show_progress=show_progress)
        np.save(work / "frames.npy", frames)
        return {"frames_file": "frames.npy", "n_frames": int(len(frames)), "bytes": int(frames.nbytes),
                "render_s": time.perf_counter() - t0}

    res = cached("pusht_frames", {"data": fingerprint(data), "size": FRAME_SIZE}, compute)
    return np.load(Path(res["_dir"]) / res["frames_file"], mmap_mode="r")
