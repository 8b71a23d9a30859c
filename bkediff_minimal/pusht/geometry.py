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
GOAL_POSE = np.array([256.0, 256.0, math.pi / 4])  #: the pose (x, y, angle) the block must be pushed to
SUCCESS_THRESHOLD = 0.95  #: the coverage of the goal at which an episode succeeds
AGENT_RADIUS = 15.0
WORKSPACE = 512.0
#: Centre of mass of the block in its local frame; the reference sets it to the mean of the two pieces' centroids.
BLOCK_COG = (BAR.mean(axis=0) + STEM.mean(axis=0)) / 2  # (0, 45)


def rotation(theta: float) -> np.ndarray:
    """The 2 x 2 matrix of the rotation by `theta` (radians, counter-clockwise)."""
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


def _orientation(clipper) -> float:
    cx = clipper[:, 0]
    cy = clipper[:, 1]
    return float(np.sign(np.sum(cx * np.roll(cy, -1) - np.roll(cx, -1) * cy)))


def _clip(subject: list, clipper: np.ndarray, orient: float | None = None) -> list:
    """Sutherland-Hodgman: the part of convex polygon `subject` inside convex polygon `clipper`.

    Plain Python floats throughout (the same IEEE operations as on numpy scalars, several times faster)."""
    # Orientation of the clipper, so "inside" is the same side for every edge.
    if orient is None:
        orient = _orientation(clipper)
    verts = [(float(x), float(y)) for x, y in clipper]
    out = [(float(x), float(y)) for x, y in subject]
    m = len(verts)
    for i in range(m):
        if not out:
            break
        ax, ay = verts[i]
        bx, by = verts[(i + 1) % m]
        ex, ey = bx - ax, by - ay
        inp, out = out, []
        n = len(inp)
        sides = [orient * (ex * (p[1] - ay) - ey * (p[0] - ax)) for p in inp]
        for j in range(n):
            p, q = inp[j], inp[(j + 1) % n]
            sp, sq = sides[j], sides[(j + 1) % n]
            if sp >= 0:
                out.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


_GOAL_CACHE: dict = {}


def _goal_pieces(goal_pose) -> tuple:
    """World vertices, orientations, bounding boxes and total area of the goal's pieces (cached per goal pose)."""
    key = tuple(float(v) for v in goal_pose)
    if key not in _GOAL_CACHE:
        goal = t_polygons(goal_pose)
        boxes = [(g[:, 0].min(), g[:, 0].max(), g[:, 1].min(), g[:, 1].max()) for g in goal]
        area = sum(_polygon_area([tuple(v) for v in g]) for g in goal)
        _GOAL_CACHE[key] = (goal, [_orientation(g) for g in goal], boxes, area)
    return _GOAL_CACHE[key]


def coverage(pose, goal_pose=GOAL_POSE) -> float:
    """Fraction of the goal T covered by the block T at `pose` (the reward's coverage)."""
    block = t_polygons(pose)
    goal, orients, boxes, goal_area = _goal_pieces(goal_pose)
    inter = 0.0
    for b in block:
        bl = [(float(x), float(y)) for x, y in b]
        bx0, bx1, by0, by1 = b[:, 0].min(), b[:, 0].max(), b[:, 1].min(), b[:, 1].max()
        for g, o, (gx0, gx1, gy0, gy1) in zip(goal, orients, boxes):
            # Quick reject by bounding boxes: most pairs do not overlap far from the goal.
            if bx1 < gx0 or gx1 < bx0 or by1 < gy0 or gy1 < by0:
                continue
            inter += _polygon_area(_clip(bl, g, o))
    return inter / goal_area


def reward_from_coverage(cov: float) -> float:
    """Reward of the standard task: clip(coverage / 0.95, 0, 1)."""
    return float(np.clip(cov / SUCCESS_THRESHOLD, 0.0, 1.0))
