"""A uniform Cartesian grid and its boundary handling (the level-set method's state space).

Nodes include both end points: axis i has ``n_i`` nodes ``lo_i + k dx_i``, ``dx_i = (hi_i - lo_i) / (n_i - 1)``
(so the 101 x 101 grid on [0, 25]^2 of the paper has dx = 0.25). Finite differences need values beyond the edge;
they come from *ghost nodes* filled by the boundary condition of each axis:

* ``"extrapolate"``: linear extrapolation from the two outermost nodes (the default of level-set toolboxes for a
  signed-distance-like function: it keeps the slope at the edge, so information only leaves the grid there);
* ``"periodic"``: the axis wraps around (then ``hi`` is identified with ``lo`` and the last node is *not*
  duplicated: ``dx = (hi - lo) / n``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import check_int, check_numbers

BOUNDARIES = ("extrapolate", "periodic")


@dataclass(frozen=True)
class Grid:
    """A uniform grid: ``lo``, ``hi``, ``shape`` per axis and a boundary condition per axis."""

    lo: tuple
    hi: tuple
    shape: tuple
    boundary: tuple = ()

    def __post_init__(self):
        lo, hi = check_numbers("lo", self.lo), check_numbers("hi", self.hi)  # finite: NaN or inf bounds refused
        shape = tuple(check_int("shape", n, 3, what="shape (at least 3 nodes per axis)") for n in self.shape)
        if not (len(lo) == len(hi) == len(shape) >= 1):
            raise ValueError(f"lo={self.lo!r}, hi={self.hi!r}, shape={self.shape!r} must have the same length >= 1")
        if any(h <= l for l, h in zip(lo, hi)):
            raise ValueError(f"hi={self.hi!r} must exceed lo={self.lo!r} on every axis")
        if any(n < 3 for n in shape):
            raise ValueError(f"shape={self.shape!r}: every axis needs at least 3 nodes")
        bnd = tuple(self.boundary) or ("extrapolate",) * len(shape)
        if len(bnd) != len(shape) or any(b not in BOUNDARIES for b in bnd):
            raise ValueError(f"boundary={self.boundary!r}: one of {BOUNDARIES} per axis")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "boundary", bnd)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def spacing(self) -> tuple:
        return tuple((h - l) / (n if b == "periodic" else n - 1)
                     for l, h, n, b in zip(self.lo, self.hi, self.shape, self.boundary))

    @property
    def axes(self) -> list:
        """Node coordinates of each axis."""
        return [l + dx * np.arange(n) for l, dx, n in zip(self.lo, self.spacing, self.shape)]

    @property
    def states(self) -> np.ndarray:
        """All node coordinates, shape ``(ndim, *shape)``."""
        return np.stack(np.meshgrid(*self.axes, indexing="ij"))

    def pad(self, values: np.ndarray, axis: int, width: int) -> np.ndarray:
        """`values` with `width` ghost nodes on each side of `axis`, filled by that axis's boundary condition."""
        if self.boundary[axis] == "periodic":
            return np.concatenate([np.take(values, range(-width, 0), axis),
                                   values, np.take(values, range(width), axis)], axis=axis)
        first, second = np.take(values, [0], axis), np.take(values, [1], axis)
        last, before = np.take(values, [-1], axis), np.take(values, [-2], axis)
        k = np.arange(width, 0, -1).reshape([-1 if a == axis else 1 for a in range(values.ndim)])
        left = first + k * (first - second)  # k = width .. 1 nodes left of the edge
        right = last + np.flip(k, axis) * (last - before)
        return np.concatenate([left, values, right], axis=axis)

    def interpolate(self, values: np.ndarray, point):
        """Multilinear interpolation of node `values` at one `point` (clipped to the grid box).

        `values` has shape ``grid.shape`` (returns a float) or ``(k, *grid.shape)`` (returns ``(k,)``).
        """
        point = np.asarray(point, float)
        if point.shape != (self.ndim,):
            raise ValueError(f"point has shape {point.shape}; expected ({self.ndim},)")
        check_numbers("point", point.tolist())
        values = np.asarray(values)
        if values.shape[values.ndim - self.ndim:] != self.shape:
            raise ValueError(f"values has shape {values.shape}; its trailing axes must be the grid's {self.shape}")
        idx, w = [], []
        for x, l, dx, n in zip(point, self.lo, self.spacing, self.shape):
            s = min(max((x - l) / dx, 0.0), n - 1.0)
            i = min(int(s), n - 2)
            idx.append(i)
            w.append(s - i)
        out = 0.0
        for corner in range(2 ** self.ndim):
            bits = [(corner >> a) & 1 for a in range(self.ndim)]
            weight = 1.0
            for wa, b in zip(w, bits):
                weight *= wa if b else 1.0 - wa
            if weight:
                out = out + weight * values[(Ellipsis, *[i + b for i, b in zip(idx, bits)])]
        return float(out) if values.ndim == self.ndim else np.asarray(out, float) * np.ones(values.shape[0])

    def gradient(self, values: np.ndarray) -> np.ndarray:
        """Central-difference gradient at every node (one-sided at an extrapolated edge), ``(ndim, *shape)``."""
        out = []
        for a, dx in enumerate(self.spacing):
            p = self.pad(values, a, 1)
            hi = np.take(p, range(2, p.shape[a]), a)
            lo = np.take(p, range(0, p.shape[a] - 2), a)
            out.append((hi - lo) / (2 * dx))
        return np.stack(out)


def uniform_grid(lo, hi, shape, boundary=()) -> Grid:
    """`Grid` from sequences (or scalars for a 1-D grid)."""
    as_t = lambda v: tuple(np.atleast_1d(v).tolist())
    shape = as_t(shape)
    bnd = (boundary,) * len(shape) if isinstance(boundary, str) else tuple(boundary)
    return Grid(as_t(lo), as_t(hi), shape, bnd)
