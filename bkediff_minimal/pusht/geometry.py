"""Geometry of the PushT task: the T block, the goal pose, keypoints and coverage.

The T is the union of two rectangles in the block's local frame (units: pixels of the 512 x 512 workspace), as in
Diffusion Policy's PushT (Chi et al. 2023) and `gym-pusht` 0.1.8:

* the bar    [-60, 60] x [0, 30],
* the stem   [-15, 15] x [30, 120].

A pose (x, y, theta) maps a local point v to ``R(theta) v + (x, y)``. The goal pose is (256, 256, pi/4).

*Coverage* is area(T(pose) ∩ T(goal)) / area(T(goal)). Because each T is a union of two convex pieces with
disjoint interiors, the intersection area is the sum of the four convex-convex intersection areas, computed here
by Sutherland-Hodgman clipping (exact up to rounding; `tests/test_pusht_env.py` checks it against shapely, which
the reference package uses).
"""
from __future__ import annotations

import math

import numpy as np

SCALE = 30.0
BAR = np.array([(-60.0, 30.0), (60.0, 30.0), (60.0, 0.0), (-60.0, 0.0)])  # vertex order of the reference
STEM = np.array([(-15.0, 30.0), (-15.0, 120.0), (15.0, 120.0), (15.0, 30.0)])
T_PIECES = (BAR, STEM)
T_AREA = 120.0 * 30.0 + 30.0 * 90.0  # 6300 px^2
GOAL_POSE = np.array([256.0, 256.0, math.pi / 4])
SUCCESS_THRESHOLD = 0.95
AGENT_RADIUS = 15.0
WORKSPACE = 512.0
# Centre of mass of the block in its local frame: the reference sets it to the mean of the two pieces' centroids.
BLOCK_COG = (BAR.mean(axis=0) + STEM.mean(axis=0)) / 2  # (0, 45)


def rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def transform(points: np.ndarray, pose) -> np.ndarray:
    """Local points (n, 2) to the world frame of `pose` = (x, y, theta)."""
    return points @ rotation(pose[2]).T + np.asarray(pose[:2], dtype=float)


def t_polygons(pose) -> list[np.ndarray]:
    """The two pieces of the T at `pose`, each a (4, 2) array of world vertices."""
    return [transform(p, pose) for p in T_PIECES]


def keypoints(pose) -> np.ndarray:
    """The 8 corner keypoints (8, 2) of the T at `pose` (bar corners, then stem corners, reference order)."""
    return np.concatenate(t_polygons(pose))


# ------------------------------------------------------------------------------------------- coverage
def _polygon_area(poly: list) -> float:
    """Shoelace formula (absolute value: the pieces' vertex order is clockwise in y-down coordinates)."""
    n = len(poly)
    if n < 3:
        return 0.0
    s = 0.0
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        s += x1 * y2 - x2 * y1
    return abs(s) / 2.0


def _clip(subject: list, clipper: np.ndarray) -> list:
    """Sutherland-Hodgman: the part of convex polygon `subject` inside convex polygon `clipper`."""
    # Orientation of the clipper, so "inside" is the same side for every edge.
    cx = clipper[:, 0]
    cy = clipper[:, 1]
    orient = np.sign(np.sum(cx * np.roll(cy, -1) - np.roll(cx, -1) * cy))
    out = subject
    m = len(clipper)
    for i in range(m):
        if not out:
            break
        ax, ay = clipper[i]
        bx, by = clipper[(i + 1) % m]
        inp, out = out, []

        def side(p):
            return orient * ((bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax))

        n = len(inp)
        for j in range(n):
            p, q = inp[j], inp[(j + 1) % n]
            sp, sq = side(p), side(q)
            if sp >= 0:
                out.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def coverage(pose, goal_pose=GOAL_POSE) -> float:
    """Fraction of the goal T covered by the block T at `pose` (the reward's coverage)."""
    block = t_polygons(pose)
    goal = t_polygons(goal_pose)
    inter = 0.0
    for b in block:
        bl = [tuple(v) for v in b]
        for g in goal:
            # Quick reject by bounding boxes: most pairs do not overlap far from the goal.
            if (b[:, 0].max() < g[:, 0].min() or g[:, 0].max() < b[:, 0].min()
                    or b[:, 1].max() < g[:, 1].min() or g[:, 1].max() < b[:, 1].min()):
                continue
            inter += _polygon_area(_clip(bl, g))
    goal_area = sum(_polygon_area([tuple(v) for v in g]) for g in goal)
    return inter / goal_area


def reward_from_coverage(cov: float) -> float:
    """Reward of the standard task: clip(coverage / 0.95, 0, 1)."""
    return float(np.clip(cov / SUCCESS_THRESHOLD, 0.0, 1.0))


def keypoint_error(pose, goal_pose=GOAL_POSE) -> float:
    """Mean distance (px) of the 8 keypoints to their goal positions: a smooth pose error."""
    return float(np.mean(np.linalg.norm(keypoints(pose) - keypoints(goal_pose), axis=1)))
