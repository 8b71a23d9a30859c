"""Diffusion Policy's PushT replay buffer (``pusht_cchi_v7_replay.zarr``, the human demonstrations), read into the
project's demonstration layout, frames included.

The zarr group holds every step of every episode concatenated: ``data/img`` (N, 96, 96, 3) (float32 0-255 in
Diffusion Policy's file, uint8 accepted), ``data/state`` (N, 5) [agent_x, agent_y, block_x, block_y, block_angle],
``data/action`` (N, 2) and ``meta/episode_ends`` (E,), the cumulative episode lengths (the layout
`pusht.dataset` stores as an ``.npz``). `read_replay_zarr` returns ``states``, ``actions``, ``episode_ends``,
``frames`` (uint8) and ``meta``; training takes it wherever it takes the shipped dataset
(``pusht-train --dataset path/to/pusht_cchi_v7_replay.zarr``), the frames then coming from the file instead of
the camera. The frames must be the camera's size (96 x 96); a file with another layout is refused in one line.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputFileError
from .camera import FRAME_SIZE

EXPECTED = "a zarr replay buffer with data/img, data/state, data/action and meta/episode_ends (Diffusion Policy's)"


def is_replay_zarr(path: str | Path) -> bool:
    """Does `path` name a zarr group (a folder ending in ``.zarr`` or holding a ``.zgroup``)?"""
    p = Path(path)
    return p.suffix == ".zarr" or (p.is_dir() and (p / ".zgroup").exists())


def read_replay_zarr(path: str | Path) -> dict:
    """The replay buffer at `path` as ``{states, actions, episode_ends, frames, meta}`` (frames uint8)."""
    import zarr  # a reader of one file format: loaded only for such a file

    path = Path(path)
    if not path.exists():
        raise InputFileError("no such replay buffer", "dataset", str(path), EXPECTED)
    try:
        root = zarr.open_group(str(path), mode="r")
        img, state, action = root["data/img"], root["data/state"], root["data/action"]
        ends = np.asarray(root["meta/episode_ends"][:], dtype=np.int64)
    except (KeyError, ValueError, OSError, TypeError) as e:
        raise InputFileError(f"not a PushT replay buffer ({type(e).__name__}: {str(e)[:80]})", "dataset", str(path),
                             EXPECTED) from None
    n = state.shape[0]
    if state.ndim != 2 or state.shape[1] != 5 or action.shape != (n, 2):
        raise InputFileError(f"data/state {state.shape} and data/action {action.shape} are not (N, 5) and (N, 2)",
                             "dataset", str(path), EXPECTED)
    if img.shape != (n, FRAME_SIZE, FRAME_SIZE, 3):
        raise InputFileError(f"data/img is {img.shape}, not (N={n}, {FRAME_SIZE}, {FRAME_SIZE}, 3)", "dataset",
                             str(path), f"frames of the camera's size ({FRAME_SIZE} x {FRAME_SIZE} RGB)")
    if len(ends) == 0 or ends[-1] != n or np.any(np.diff(np.concatenate([[0], ends])) <= 0):
        raise InputFileError(f"meta/episode_ends must increase to N={n}", "dataset", str(path), EXPECTED)
    frames = np.empty(img.shape, dtype=np.uint8)
    for i in range(0, n, 4096):  # chunk by chunk: Diffusion Policy's frames are float32, 4x the uint8 size
        block = np.asarray(img[i:i + 4096])
        if block.dtype != np.uint8:
            if not (np.isfinite(block).all() and block.min() >= 0 and block.max() <= 255):
                raise InputFileError("data/img holds values outside 0-255", "dataset", str(path), EXPECTED)
            block = np.rint(block).astype(np.uint8)
        frames[i:i + len(block)] = block
    return {"states": np.asarray(state[:], dtype=np.float64), "actions": np.asarray(action[:], dtype=np.float64),
            "episode_ends": ends, "frames": frames, "meta": {"source": str(path), "format": "zarr replay buffer"}}
