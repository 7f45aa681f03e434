"""Line of sight on the navigation grid: what a viewpoint can see, and how much it would learn there.

A viewpoint sees a cell when the straight line from its centre to the cell's centre crosses no occupied cell
(the LIDAR's scan plane; a 2D ray). Unknown cells do not block: what is behind them is unknown, and the
expected information of a viewpoint counts it as the sensor would reveal it if it were free (the usual
optimistic next-best-view model). Occupied cells do: unknown space behind a wall, or the neighbouring dead end
of a maze, is not seen from here, however close.

- `expected_information(nav, ...)`: for every candidate cell, the number of cells still to see within
  `radius` that are in its line of sight, each weighted by how much of it is still unknown (1 for an
  unknown cell, 1 − known fraction for a free cell not yet seen well, 0 for a cell seen well). In cells
  (0.25 m² each at 0.5 m).
- `visible_within(nav, x, y, radius)`: the cells a viewpoint at (x, y) sees within `radius` (bool mask).

Rays are cast from the cell centre every 360° / n, cell by cell (a ray enters every cell it crosses, so it
cannot slip through a wall of edge-connected cells), with n chosen so that neighbouring rays are at most a
cell apart at `radius`. Each cell counts once per viewpoint; the viewpoint's own cell counts too. Pure: arrays in, arrays out; the kernels are numba-compiled (cached on disk).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quadscout.services.navigation.navgrid import NavGrid

FREE, OCCUPIED, UNKNOWN = 0, 1, 2


def cell_classes(nav: NavGrid) -> np.ndarray:
    """uint8 (height, width): FREE, OCCUPIED or UNKNOWN per navigation cell."""
    out = np.full(nav.spec.shape, UNKNOWN, np.uint8)
    out[nav.free] = FREE
    out[nav.occupied] = OCCUPIED
    return out


def unseen_weight(nav: NavGrid, seen_well_fraction: float) -> np.ndarray:
    """float64 (height, width): how much of each cell is still to see (1 unknown, 1 − known fraction for a
    free cell seen less than seen_well_fraction, 0 otherwise)."""
    w = np.zeros(nav.spec.shape)
    w[nav.unknown] = 1.0
    partly = nav.free & (nav.known_fraction < seen_well_fraction)
    w[partly] = 1.0 - nav.known_fraction[partly]
    return w


def n_rays(radius_cells: float) -> int:
    """Rays per viewpoint so that neighbouring rays are at most one cell apart at the radius."""
    return max(16, int(math.ceil(2.0 * math.pi * max(radius_cells, 1.0))))


@njit(cache=True, inline="always")
def ray_walk_start(ox, oy, dx, dy):
    """The start of a walk along the cells of a ray (Amanatides & Woo: every cell the ray enters, in order, so
    it cannot slip through a wall of edge-connected cells) from (ox, oy) along the unit direction (dx, dy),
    both in cell units: (ix, iy) the start cell, (sx, sy) the step on each axis, (tx, ty) the ray's length to
    the first cell border on each axis, (ddx, ddy) its length across one cell on each axis."""
    ix, iy = int(math.floor(ox)), int(math.floor(oy))
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    tx = ((ix + (1 if dx > 0 else 0)) - ox) / dx if dx != 0.0 else np.inf
    ty = ((iy + (1 if dy > 0 else 0)) - oy) / dy if dy != 0.0 else np.inf
    ddx = abs(1.0 / dx) if dx != 0.0 else np.inf
    ddy = abs(1.0 / dy) if dy != 0.0 else np.inf
    return ix, iy, sx, sy, tx, ty, ddx, ddy


@njit(cache=True, inline="always")
def ray_walk_step(ix, iy, sx, sy, tx, ty, ddx, ddy):
    """One cell on along the walk of ray_walk_start: (t, ix, iy, tx, ty), t the ray's length (cell units) where
    it enters the new cell (ix, iy)."""
    if tx < ty:
        return tx, ix + sx, iy, tx + ddx, ty
    return ty, ix, iy + sy, tx, ty + ddy


@njit(cache=True, inline="always")
def _cast(classes, ox, oy, a, radius, stamp, k, weight, out):
    """Walk the cells of the ray from (ox, oy) (cell units) at angle a up to `radius`, in order (ray_walk_start),
    stopping at the first occupied cell. Cells not yet stamped k are stamped and their weight added; returns
    the sum."""
    h, w = classes.shape
    ix, iy, sx, sy, tx, ty, ddx, ddy = ray_walk_start(ox, oy, math.cos(a), math.sin(a))
    total = 0.0
    while True:
        t, ix, iy, tx, ty = ray_walk_step(ix, iy, sx, sy, tx, ty, ddx, ddy)
        if t > radius or ix < 0 or iy < 0 or ix >= w or iy >= h:
            break
        if classes[iy, ix] == 1:
            break
        if stamp[iy, ix] != k:
            stamp[iy, ix] = k
            total += weight[iy, ix]
            out[iy, ix] = True
    return total


@njit(cache=True)
def _gain_kernel(classes, weight, cand_y, cand_x, radius, nrays):
    h, w = classes.shape
    out = np.zeros(cand_y.shape[0])
    stamp = np.full((h, w), -1, np.int64)
    seen = np.zeros((h, w), np.bool_)  # unused here (the mask of the last viewpoint)
    for k in range(cand_y.shape[0]):
        cy, cx = cand_y[k], cand_x[k]
        stamp[cy, cx] = k
        total = weight[cy, cx]
        for r in range(nrays):
            total += _cast(classes, cx + 0.5, cy + 0.5, 2.0 * math.pi * (r + 0.5) / nrays, radius, stamp, k,
                           weight, seen)
        out[k] = total
    return out


@njit(cache=True)
def _visible_kernel(classes, cy, cx, radius, nrays, out):
    h, w = classes.shape
    stamp = np.full((h, w), -1, np.int64)
    weight = np.zeros((h, w))
    iy0, ix0 = int(math.floor(cy)), int(math.floor(cx))
    if 0 <= ix0 < w and 0 <= iy0 < h:
        out[iy0, ix0] = True
        stamp[iy0, ix0] = 0
    for r in range(nrays):
        _cast(classes, cx, cy, 2.0 * math.pi * (r + 0.5) / nrays, radius, stamp, 0, weight, out)


@njit(cache=True)
def _cluster_kernel(classes, weight, labels, n_labels, cand_y, cand_x, radius, count_radius, nrays):
    """Per candidate: the weighted cells in sight within `radius` (as _gain_kernel) and, per label >= 0, how
    many cells of that label are in sight within count_radius. One ray cast out to the larger radius."""
    h, w = classes.shape
    info = np.zeros(cand_y.shape[0])
    counts = np.zeros((cand_y.shape[0], n_labels), np.int32)
    stamp = np.full((h, w), -1, np.int64)
    seen = np.zeros((h, w), np.bool_)
    rmax = max(radius, count_radius)
    for k in range(cand_y.shape[0]):
        cy, cx = cand_y[k], cand_x[k]
        R = int(rmax) + 2
        y0, y1 = max(cy - R, 0), min(cy + R + 1, h)
        x0, x1 = max(cx - R, 0), min(cx + R + 1, w)
        seen[y0:y1, x0:x1] = False
        stamp[cy, cx] = k
        seen[cy, cx] = True
        for r in range(nrays):
            _cast(classes, cx + 0.5, cy + 0.5, 2.0 * math.pi * (r + 0.5) / nrays, rmax, stamp, k, weight, seen)
        total = 0.0
        for iy in range(y0, y1):
            for ix in range(x0, x1):
                if seen[iy, ix]:
                    d2 = (iy - cy) * (iy - cy) + (ix - cx) * (ix - cx)
                    if d2 <= radius * radius:
                        total += weight[iy, ix]
                    if labels[iy, ix] >= 0 and d2 <= count_radius * count_radius:
                        counts[k, labels[iy, ix]] += 1
        info[k] = total
    return info, counts


def cluster_views(nav: NavGrid, labels: np.ndarray, n_labels: int, radius: float, count_radius: float,
                  seen_well_fraction: float, cand_y: np.ndarray, cand_x: np.ndarray,
                  classes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For each candidate viewpoint (cells cand_y, cand_x): its expected information within `radius` m (the
    cells in sight whose centres are within it, weighted as expected_information) and, for each label
    0 … n_labels − 1 of `labels` (int, −1 for none), how many cells of that label it has in sight within
    count_radius m: (info (n,), counts (n, n_labels))."""
    cls = cell_classes(nav) if classes is None else classes
    res = nav.spec.resolution
    r, rc = radius / res, count_radius / res
    if len(cand_y) == 0 or n_labels == 0:
        return np.zeros(len(cand_y)), np.zeros((len(cand_y), n_labels), np.int32)
    return _cluster_kernel(cls, unseen_weight(nav, seen_well_fraction), labels.astype(np.int64), int(n_labels),
                           # contiguous: the signature warm_up compiled (a column of an (n, 2) array is not,
                           # and would compile a second kernel, ~1.7 s, inside the first plan)
                           np.ascontiguousarray(cand_y, np.int64), np.ascontiguousarray(cand_x, np.int64),
                           float(r), float(rc),
                           n_rays(max(r, rc)))


def expected_information(nav: NavGrid, radius: float, seen_well_fraction: float,
                         candidates: np.ndarray | None = None, classes: np.ndarray | None = None,
                         excluding: np.ndarray | None = None) -> np.ndarray:
    """float64 (height, width): per candidate cell (bool mask; default every free cell), the weighted count of
    cells still to see within `radius` m in its line of sight (module docstring); 0 elsewhere. With
    `excluding` (bool mask) only the cells outside it count: what a viewpoint would see that another does
    not."""
    spec = nav.spec
    out = np.zeros(spec.shape)
    r = radius / spec.resolution
    if r <= 0:
        return out
    cand = nav.free if candidates is None else candidates
    iy, ix = np.nonzero(cand)
    if iy.size == 0:
        return out
    cls = cell_classes(nav) if classes is None else classes
    weight = unseen_weight(nav, seen_well_fraction)
    if excluding is not None:
        weight[excluding] = 0.0
    out[iy, ix] = _gain_kernel(cls, weight, iy.astype(np.int64),
                               ix.astype(np.int64), float(r), n_rays(r))
    return out


def visible_within(nav: NavGrid, x: float, y: float, radius: float,
                   classes: np.ndarray | None = None) -> np.ndarray:
    """bool (height, width): the cells whose centres are within `radius` m of the world point (x, y) and in
    its line of sight (no occupied cell on the way)."""
    spec = nav.spec
    out = np.zeros(spec.shape, bool)
    r = radius / spec.resolution
    cls = cell_classes(nav) if classes is None else classes
    fx = (x - spec.origin_x) / spec.resolution
    fy = (y - spec.origin_y) / spec.resolution
    _visible_kernel(cls, float(fy), float(fx), float(r), n_rays(r), out)
    return out


def warm_up() -> None:
    """Compile (or load) the kernels before the first map arrives."""
    cls = np.zeros((4, 4), np.uint8)
    _gain_kernel(cls, np.zeros((4, 4)), np.array([1], np.int64), np.array([1], np.int64), 2.0, 16)
    _visible_kernel(cls, 1.5, 1.5, 2.0, 16, np.zeros((4, 4), bool))
    _cluster_kernel(cls, np.zeros((4, 4)), np.full((4, 4), -1, np.int64), 1, np.array([1], np.int64),
                    np.array([1], np.int64), 2.0, 2.0, 16)
