"""Headless rendering of PushT for people (PIL only): frames, GIFs and a rollout grid.

The 96 x 96 image a policy observes is another drawing, gym-pusht's own (`pusht.camera`).

Image coordinates are the workspace's (x right, y down, as the reference draws with pygame), scaled by size / 512.
Frames are drawn at 3x supersampling and downsampled with a box filter, so edges are crisp but not jagged.
Colours follow the reference: goal LightGreen, block LightSlateGray, agent RoyalBlue, action a red cross.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw

from .geometry import AGENT_RADIUS, GOAL_POSE, WORKSPACE, t_polygons

WHITE = (255, 255, 255)
GOAL = (144, 238, 144)
BLOCK = (119, 136, 153)
AGENT = (65, 105, 225)
WALL = (211, 211, 211)
ACTION = (220, 20, 20)
_SUPERSAMPLE = 3


def _draw(state, size: int, action=None, goal_pose=GOAL_POSE, outline: bool = True) -> Image.Image:
    ss = size * _SUPERSAMPLE
    k = ss / WORKSPACE
    img = Image.new("RGB", (ss, ss), WHITE)
    d = ImageDraw.Draw(img)
    lw = max(1, int(round(2 * k)))
    for a, b in [((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506))]:
        d.line([(a[0] * k, a[1] * k), (b[0] * k, b[1] * k)], fill=WALL, width=2 * lw)
    for poly in t_polygons(goal_pose):
        d.polygon([tuple(p * k) for p in poly], fill=GOAL)
    block = t_polygons(state[2:5])
    for poly in block:
        d.polygon([tuple(p * k) for p in poly], fill=BLOCK)
    if outline:  # the goal's outline on top, so the residual misalignment stays visible
        for poly in t_polygons(goal_pose):
            pts = [tuple(p * k) for p in poly]
            d.line(pts + [pts[0]], fill=(34, 139, 34), width=lw)
    r = AGENT_RADIUS * k
    ax, ay = state[0] * k, state[1] * k
    d.ellipse([ax - r, ay - r, ax + r, ay + r], fill=AGENT)
    if action is not None:
        cx, cy = float(action[0]) * k, float(action[1]) * k
        m = 8 * k
        d.line([(cx - m, cy), (cx + m, cy)], fill=ACTION, width=lw)
        d.line([(cx, cy - m), (cx, cy + m)], fill=ACTION, width=lw)
    return img.resize((size, size), Image.BOX)


def render_state(state: Sequence[float], size: int = 256, action=None, goal_pose=GOAL_POSE) -> np.ndarray:
    """RGB frame (size, size, 3) uint8 of `state` = [ax, ay, bx, by, angle], with the commanded `action` if given."""
    return np.asarray(_draw(np.asarray(state, dtype=float), int(size), action, goal_pose))


def save_gif(frames: Sequence[np.ndarray], path, fps: int = 10) -> Path:
    """Write `frames` (each (H, W, 3) uint8) as a looping animated GIF.

    The file is written beside `path` and renamed onto it, so a reader never sees a half-written GIF (the notebook
    tests and the strict build run the same chapter side by side and write the same artifact)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    if not imgs:
        raise ValueError("frames must hold at least one frame")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0,
                     optimize=True)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def episode_frames(states: np.ndarray, actions: np.ndarray | None = None, size: int = 256, every: int = 1):
    """Frames of an episode: `states` (T, 5), `actions` (T, 2) the action taken *from* each state."""
    out = []
    for t in range(0, len(states), every):
        a = None if actions is None or t >= len(actions) else actions[t]
        out.append(render_state(states[t], size=size, action=a))
    return out


def rollout_grid(states: np.ndarray, actions: np.ndarray | None = None, rows: int = 3, cols: int = 4,
                 size: int = 200, title: str | None = None, rewards: np.ndarray | None = None):
    """A rows x cols matplotlib figure of frames evenly spaced along an episode (the paper's rollout figure)."""
    import matplotlib.pyplot as plt

    n = rows * cols
    idx = np.unique(np.linspace(0, len(states) - 1, n).round().astype(int))
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.3 * rows))
    for ax in np.ravel(axes):
        ax.axis("off")
    for ax, t in zip(np.ravel(axes), idx):
        a = None if actions is None or t >= len(actions) else actions[t]
        ax.imshow(render_state(states[t], size=size, action=a))
        label = f"step {t}"
        if rewards is not None and t < len(rewards):
            label += f", r={rewards[t]:.2f}"
        ax.set_title(label, fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
