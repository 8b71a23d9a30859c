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


class FrameBuffer:
    """Frames of some episodes of a demonstration buffer, indexed by the buffer's own rows: ``buf[rows]`` is
    (..., 96, 96, 3) uint8 for rows of those episodes (a row of another episode is refused)."""

    def __init__(self, frames: np.ndarray, rows: np.ndarray, n_rows: int):
        self.frames = frames
        self._slot = np.full(int(n_rows), -1, dtype=np.int64)
        self._slot[np.asarray(rows)] = np.arange(len(rows))

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def shape(self) -> tuple:
        """(frames, height, width, 3) of the rendered frames."""
        return self.frames.shape

    def __getitem__(self, rows) -> np.ndarray:
        slot = self._slot[np.asarray(rows)]
        if (slot < 0).any():
            raise IndexError("rows of episodes whose frames were not rendered")
        return self.frames[slot]


def episode_rows(data: dict, episodes) -> np.ndarray:
    """The buffer rows of `episodes` (indices into episode_ends), in buffer order."""
    ends = np.asarray(data["episode_ends"])
    starts = np.concatenate([[0], ends[:-1]])
    return np.concatenate([np.arange(starts[e], ends[e]) for e in sorted(int(e) for e in episodes)])


def demonstration_frames(data: dict | None = None, episodes=None, show_progress: bool = True) -> FrameBuffer:
    """The frames of the demonstration buffer (default: the shipped dataset), of `episodes` only (default all:
    26,177 frames, 0.72 GB, about a minute to render), rendered once into the artifact cache and read memory-mapped.
    A buffer that brings its own frames (``data["frames"]``, Diffusion Policy's zarr: `replay_buffer`) is used as
    it is."""
    data = load() if data is None else data
    n = len(data["states"])
    if "frames" in data:
        return FrameBuffer(data["frames"], np.arange(n), n)
    if "seeds" not in data:
        raise ValueError("the demonstrations carry neither frames nor the seeds to replay them from (a file written "
                         "by pusht-dataset has both seeds and states)")
    eps = sorted({int(e) for e in (range(len(data["episode_ends"])) if episodes is None else episodes)})
    rows = episode_rows(data, eps)

    def compute(work: Path) -> dict:
        t0 = time.perf_counter()
        frames = replay_frames(data, episodes=eps, show_progress=show_progress)
        np.save(work / "frames.npy", frames)
        return {"frames_file": "frames.npy", "n_frames": int(len(frames)), "bytes": int(frames.nbytes),
                "render_s": time.perf_counter() - t0}

    key = {"data": fingerprint(data), "size": FRAME_SIZE,
           "episodes": "all" if len(eps) == len(data["episode_ends"]) else eps}
    res = cached("pusht_frames", key, compute)
    return FrameBuffer(np.load(Path(res["_dir"]) / res["frames_file"], mmap_mode="r"), rows, n)
