"""Multi-resolution log-odds occupancy grid (Hector SLAM's map, Kohlbrecher et al. 2011).

Each level is a log-odds grid over the same world rectangle; level k has cells of resolution * 2**k. The
rectangle grows (whole coarse cells at a time, so all levels stay aligned) when a scan reaches beyond it. A
cell's log-odds l = log(p / (1 - p)) changes by l_occ = logit(p_occupied) on a hit and l_free = logit(p_free)
when a beam passes through (Bresenham from the sensor cell to the end-point cell, end cell excluded). As in
hector_mapping, a cell gets at most one update per scan and a hit wins over a pass-through in the same scan.
Each level keeps a float32 probability cache p = 1 / (1 + exp(-l)), the map M the matcher interpolates;
unknown cells (l = 0) read 0.5.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadscout.common.grids import GridSpec


@numba.njit(cache=True, nogil=True)
def _touch(lo, prob, mark, ix, iy, delta, stamp, clamp):
    v = lo[iy, ix] + delta
    if v > clamp:
        v = clamp
    elif v < -clamp:
        v = -clamp
    lo[iy, ix] = v
    prob[iy, ix] = 1.0 / (1.0 + math.exp(-v))
    mark[iy, ix] = stamp


@numba.njit(cache=True, nogil=True)
def update_level(lo, prob, mark, seen, scan_id, sx, sy, ex, ey, l_occ, l_free, clamp):
    """Ray-cast one scan into one level. sx, sy: sensor position, ex, ey: end points, all in cell units
    ((world - origin) / resolution). mark holds 2*id for "freed in scan id" and 2*id+1 for "hit in scan
    id"."""
    h, w = lo.shape
    free_stamp = 2 * scan_id
    occ_stamp = 2 * scan_id + 1
    x0 = int(math.floor(sx))
    y0 = int(math.floor(sy))
    for k in range(ex.shape[0]):
        x1 = int(math.floor(ex[k]))
        y1 = int(math.floor(ey[k]))
        # Bresenham from (x0, y0) to (x1, y1), the end cell excluded
        dx = abs(x1 - x0)
        dy = -abs(y1 - y0)
        stx = 1 if x0 < x1 else -1
        sty = 1 if y0 < y1 else -1
        err = dx + dy
        x = x0
        y = y0
        while x != x1 or y != y1:
            if 0 <= x < w and 0 <= y < h and mark[y, x] < free_stamp:
                _touch(lo, prob, mark, x, y, l_free, free_stamp, clamp)
                seen[y, x] = True
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x += stx
            if e2 <= dx:
                err += dx
                y += sty
        if 0 <= x1 < w and 0 <= y1 < h and mark[y1, x1] < occ_stamp:
            d = l_occ
            if mark[y1, x1] == free_stamp:
                d -= l_free  # undo this scan's pass-through: the hit wins
            _touch(lo, prob, mark, x1, y1, d, occ_stamp, clamp)
            seen[y1, x1] = True


@numba.njit(cache=True, nogil=True)
def occupancy_level(prob, seen):
    """int8 OccupancyGrid data of a level from its probability cache: round(100 p), −1 where never observed.

    The same numbers as round(100 / (1 + exp(-l))) of the log-odds l (p is their float32 logistic)
    in one pass, without an exp per cell: on a map2-sized grid (2.6 M cells) 1 ms instead of 180 ms, and the
    map is converted at every map/grid publication (2 Hz) and every snapshot."""
    h, w = prob.shape
    out = np.empty((h, w), np.int8)
    for i in range(h):
        for j in range(w):
            out[i, j] = np.int8(np.rint(prob[i, j] * np.float32(100.0))) if seen[i, j] else np.int8(-1)
    return out


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


class GridLevel:
    """One resolution level: log-odds, probability cache, per-scan marks and the observed mask."""

    def __init__(self, resolution: float, width: int, height: int):
        self.resolution = resolution
        self.log_odds = np.zeros((height, width), np.float32)
        self.prob = np.full((height, width), 0.5, np.float32)
        self.mark = np.zeros((height, width), np.int64)
        self.seen = np.zeros((height, width), np.bool_)

    @property
    def shape(self) -> tuple[int, int]:
        return self.log_odds.shape

    def pad(self, left: int, bottom: int, right: int, top: int) -> None:
        """Grow by whole cells on each side (cells)."""
        pw = ((bottom, top), (left, right))
        self.log_odds = np.pad(self.log_odds, pw)
        self.prob = np.pad(self.prob, pw, constant_values=0.5)
        self.mark = np.pad(self.mark, pw)
        self.seen = np.pad(self.seen, pw)


class MultiResGrid:
    """Levels over one world rectangle [origin, origin + size), grown on demand.

    resolution: finest cell (m); levels: count, level k has cell resolution * 2**k; size: initial side (m),
    centred on `centre` (world frame, m).
    """

    def __init__(
        self,
        resolution: float = 0.05,
        levels: int = 3,
        size: float = 20.0,
        centre: tuple[float, float] = (0.0, 0.0),
        p_occupied: float = 0.9,
        p_free: float = 0.4,
        clamp: float = 50.0,
        max_size: float = 400.0,
    ):
        if levels < 1:
            raise ValueError("levels must be >= 1")
        self.resolution = float(resolution)
        self.n_levels = int(levels)
        self.coarse = self.resolution * 2 ** (self.n_levels - 1)
        n = max(1, int(math.ceil(size / self.coarse)))
        self.origin_x = centre[0] - n * self.coarse / 2.0
        self.origin_y = centre[1] - n * self.coarse / 2.0
        self.nx_coarse = n  # width of the rectangle in coarsest cells
        self.ny_coarse = n
        self.l_occ = _logit(p_occupied)
        self.l_free = _logit(p_free)
        self.clamp = float(clamp)
        self.max_size = float(max_size)
        self.scan_id = 0
        self.levels = [
            GridLevel(
                self.resolution * 2**k, n * 2 ** (self.n_levels - 1 - k), n * 2 ** (self.n_levels - 1 - k)
            )
            for k in range(self.n_levels)
        ]

    def spec(self, level: int = 0) -> GridSpec:
        lv = self.levels[level]
        return GridSpec(self.origin_x, self.origin_y, lv.resolution, lv.shape[1], lv.shape[0])

    def ensure(self, xmin: float, ymin: float, xmax: float, ymax: float, margin: float = 0.0) -> bool:
        """Grow the rectangle (whole coarse cells) so that it covers the box; False if max_size forbids it
        (the grid then grows as far as allowed and the caller's points beyond are simply not mapped)."""
        c = self.coarse
        x_hi = self.origin_x + self.nx_coarse * c
        y_hi = self.origin_y + self.ny_coarse * c
        left = max(0, int(math.ceil((self.origin_x - (xmin - margin)) / c))) if xmin < self.origin_x else 0
        bottom = max(0, int(math.ceil((self.origin_y - (ymin - margin)) / c))) if ymin < self.origin_y else 0
        right = max(0, int(math.ceil(((xmax + margin) - x_hi) / c))) if xmax >= x_hi else 0
        top = max(0, int(math.ceil(((ymax + margin) - y_hi) / c))) if ymax >= y_hi else 0
        if not (left or bottom or right or top):
            return True
        limit = int(self.max_size / c)
        ok = True
        while self.nx_coarse + left + right > limit and (left or right):
            ok = False
            if left >= right:
                left -= 1
            else:
                right -= 1
        while self.ny_coarse + bottom + top > limit and (bottom or top):
            ok = False
            if bottom >= top:
                bottom -= 1
            else:
                top -= 1
        if left or bottom or right or top:
            for k, lv in enumerate(self.levels):
                f = 2 ** (self.n_levels - 1 - k)
                lv.pad(left * f, bottom * f, right * f, top * f)
            self.origin_x -= left * c
            self.origin_y -= bottom * c
            self.nx_coarse += left + right
            self.ny_coarse += bottom + top
        return ok

    def update(self, sensor_xy: tuple[float, float], ends_x: np.ndarray, ends_y: np.ndarray) -> None:
        """Integrate one scan: sensor position and beam end points (hits only), world frame, m."""
        self.scan_id += 1
        ex = np.asarray(ends_x, np.float64)
        ey = np.asarray(ends_y, np.float64)
        for lv in self.levels:
            r = lv.resolution
            update_level(
                lv.log_odds,
                lv.prob,
                lv.mark,
                lv.seen,
                self.scan_id,
                (sensor_xy[0] - self.origin_x) / r,
                (sensor_xy[1] - self.origin_y) / r,
                (ex - self.origin_x) / r,
                (ey - self.origin_y) / r,
                self.l_occ,
                self.l_free,
                self.clamp,
            )

    def occupancy(self, level: int = 0) -> tuple[GridSpec, np.ndarray]:
        """int8 OccupancyGrid data (−1 unknown, 0–100) of a level, with its GridSpec."""
        lv = self.levels[level]
        return self.spec(level), occupancy_level(lv.prob, lv.seen)
