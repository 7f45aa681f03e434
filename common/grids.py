"""2D grid conventions shared by the mapper, navigation and metrics.

A grid covers the rectangle [origin_x, origin_x + width*resolution) × [origin_y, origin_y + height*resolution)
in the world (= map) frame. Arrays are shaped (height, width) and indexed [iy, ix]; cell (ix, iy) spans
[origin + i*res, origin + (i+1)*res). Occupancy as ROS's OccupancyGrid: int8, −1 unknown, 0–100 the
probability (percent) that the cell is occupied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UNKNOWN = -1
# ROS map_server's classes of an occupancy percent: occupied at or above, free at or below (the services'
# occupied_threshold / free_threshold default to these)
OCCUPIED_THRESHOLD = 65
FREE_THRESHOLD = 25


@dataclass(frozen=True)
class GridSpec:
    """Geometry of a grid: metres, world frame."""

    origin_x: float
    origin_y: float
    resolution: float
    width: int
    height: int

    def world_to_cell(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Integer cell indices (ix, iy) of world points; may fall outside the grid."""
        ix = np.floor((np.asarray(x) - self.origin_x) / self.resolution).astype(np.int64)
        iy = np.floor((np.asarray(y) - self.origin_y) / self.resolution).astype(np.int64)
        return ix, iy

    def cell_to_world(self, ix: np.ndarray | int, iy: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of cell centres."""
        x = self.origin_x + (np.asarray(ix) + 0.5) * self.resolution
        y = self.origin_y + (np.asarray(iy) + 0.5) * self.resolution
        return x, y

    def contains(self, ix: np.ndarray | int, iy: np.ndarray | int) -> np.ndarray:
        ix, iy = np.asarray(ix), np.asarray(iy)
        return (ix >= 0) & (ix < self.width) & (iy >= 0) & (iy < self.height)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @staticmethod
    def covering(xmin: float, ymin: float, xmax: float, ymax: float, resolution: float, margin: float = 0.0) -> GridSpec:
        """The smallest grid at `resolution` that covers the box grown by `margin` (m)."""
        x0, y0 = xmin - margin, ymin - margin
        w = int(np.ceil((xmax + margin - x0) / resolution))
        h = int(np.ceil((ymax + margin - y0) / resolution))
        return GridSpec(x0, y0, resolution, max(w, 1), max(h, 1))


def occupancy_to_classes(data: np.ndarray, occupied_threshold: int = OCCUPIED_THRESHOLD,
                         free_threshold: int = FREE_THRESHOLD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boolean masks (free, occupied, unknown) of an int8 occupancy array, with ROS map_server's thresholds."""
    unknown = data < 0
    occupied = (data >= occupied_threshold) & ~unknown
    free = (data <= free_threshold) & ~unknown
    return free, occupied, unknown


_compiled_count_classes = None


def count_classes(occupancy, tix, tiy, target_w, target_h, occupied_threshold, free_threshold):
    """(total, free, occupied) counts of int8 occupancy cells per cell of a target grid, each flat (row-major,
    target_h x target_w), classes as in occupancy_to_classes. tix[j] / tiy[i]: the target column / row of
    column j / row i of `occupancy` (out of range: not counted). One pass in numba, where bincounts or
    block sums over the map took a third of the metrics service's CPU on map2 (the map comes at 2 Hz)."""
    global _compiled_count_classes
    if _compiled_count_classes is None:
        # numba here, not at import: every service's config imports this module's thresholds (through the
        # params modules), and importing numba is a second of each one's start-up
        import numba

        _compiled_count_classes = numba.njit(cache=True, nogil=True)(_count_classes)
    return _compiled_count_classes(occupancy, tix, tiy, target_w, target_h, occupied_threshold, free_threshold)


def _count_classes(occupancy, tix, tiy, target_w, target_h, occupied_threshold, free_threshold):
    n_total = np.zeros(target_w * target_h, np.int32)
    n_free = np.zeros(target_w * target_h, np.int32)
    n_occ = np.zeros(target_w * target_h, np.int32)
    for i in range(occupancy.shape[0]):
        ty = tiy[i]
        if ty < 0 or ty >= target_h:
            continue
        row = ty * target_w
        for j in range(occupancy.shape[1]):
            tx = tix[j]
            if tx < 0 or tx >= target_w:
                continue
            k = row + tx
            v = occupancy[i, j]
            n_total[k] += 1
            n_occ[k] += v >= occupied_threshold
            n_free[k] += (v >= 0) & (v <= free_threshold)  # −1 is unknown
    return n_total, n_free, n_occ


def warm_up() -> None:
    """Compile (or load from numba's cache) count_classes before a service says it is alive."""
    one = np.zeros(1, np.int64)
    count_classes(np.zeros((1, 1), np.int8), one, one, 1, 1, OCCUPIED_THRESHOLD, FREE_THRESHOLD)
