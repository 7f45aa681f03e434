"""The navigation grid: the mapper's occupancy grid seen at the planner's resolution (thesis mapResolution).

It is derived from the mapper's int8 grid (common.grids: -1 unknown, 0-100 percent occupied, 0.05 m cells),
not a second map, and covers the whole of it: each navigation cell is a k x k block of mapper cells, k =
round(map_resolution / mapper resolution); the last row/column of blocks is padded with unknown.

A navigation cell is
- occupied if at least `min_occupied_cells` (default 1) of its mapper cells are occupied (>=
  occupied_threshold): a wall is one or two mapper cells thick, so anything softer (a majority vote) would
  erase it and let a path through it;
- free if it is not occupied and at least `min_free_fraction` (default 1/2) of its mapper cells are known free
  (<= free_threshold): the cell has been seen, and what was seen of it is empty;
- unknown otherwise (not seen enough, or only uncertain values).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from quadscout.common.grids import GridSpec, count_classes


@dataclass(frozen=True)
class NavGrid:
    """Boolean class masks of the navigation grid, (height, width), indexed [iy, ix]."""

    spec: GridSpec
    free: np.ndarray
    occupied: np.ndarray
    unknown: np.ndarray
    known_fraction: np.ndarray  # float, fraction of the cell's mapper cells that are known (free or occupied)
    fine_spec: GridSpec | None = None  # the mapper's grid, for the metric clearance
    fine_occupied: np.ndarray | None = field(default=None, repr=False)  # its occupied cells (bool)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        ix, iy = self.spec.world_to_cell(x, y)
        return int(ix), int(iy)

    def centre_of(self, ix: int, iy: int) -> tuple[float, float]:
        x, y = self.spec.cell_to_world(ix, iy)
        return float(x), float(y)

    def all_free_within(self, clearance: int) -> np.ndarray:
        """Cells whose whole (2c+1)^2 square is free; the square must lie inside the grid."""
        return _clear(~self.free, clearance, outside_bad=True)

    def passable(self, clearance: int, unknown_ok: bool = False) -> np.ndarray:
        """Where the vehicle may be: the cell is free (or unknown if allowed) and no occupied cell within
        `clearance` cells; if unknown is not allowed, no unknown cell within `clearance` either."""
        base = (self.free | self.unknown) if unknown_ok else self.free
        bad = self.occupied if unknown_ok else ~self.free
        return base & _clear(bad, clearance, outside_bad=not unknown_ok)

    def clearance_m(self, reach: float = 2.0) -> np.ndarray:
        """Metric clearance (m) of each cell's centre, capped at `reach`: the distance to the nearest occupied
        mapper cell's edge (the fine grid, not the navigation cells, so a wall at the far side of the
        neighbouring cell counts as that far). 0 for occupied cells. Unknown space is not an obstacle here:
        where the vehicle may be is decided by the cell classes (free), as the thesis's clearance-0 rule;
        this only adds the distance from what is known to be solid. Cached per grid."""
        key = ("clearance", reach)
        if key in self._cache:
            return self._cache[key]
        spec = self.spec
        ix, iy = np.meshgrid(np.arange(spec.width), np.arange(spec.height))
        cx, cy = spec.cell_to_world(ix, iy)
        q = ~self.occupied
        out = np.where(q, reach, 0.0)
        if self.fine_spec is not None and self.fine_occupied is not None:
            if self.fine_occupied.any():
                fy, fx = np.nonzero(self.fine_occupied)
                ox, oy = self.fine_spec.cell_to_world(fx, fy)
                half = 0.5 * self.fine_spec.resolution
                d, _ = cKDTree(np.column_stack([ox, oy])).query(np.column_stack([cx[q], cy[q]]),
                                                                 distance_upper_bound=reach + half)
                out[q] = np.minimum(out[q], np.maximum(d - half, 0.0))
        else:  # no fine grid: the occupied navigation cells' edges
            d = ndimage.distance_transform_edt(q) * spec.resolution - 0.5 * spec.resolution
            out = np.where(q, np.minimum(out, np.maximum(d, 0.0)), 0.0)
        out.setflags(write=False)
        self._cache[key] = out
        return out


def _clear(bad: np.ndarray, clearance: int, outside_bad: bool) -> np.ndarray:
    """True where no `bad` cell lies within the (2c+1)^2 square."""
    if clearance <= 0:
        return ~bad
    size = 2 * clearance + 1
    grown = ndimage.maximum_filter(
        bad.astype(np.uint8), size=size, mode="constant", cval=1 if outside_bad else 0
    )
    return grown == 0


def coarsen_factor(fine_resolution: float, map_resolution: float) -> int:
    """Mapper cells per navigation cell along each axis (>= 1)."""
    return max(1, int(round(map_resolution / fine_resolution)))


def build_navgrid(
    fine_spec: GridSpec,
    occupancy: np.ndarray,
    map_resolution: float = 0.5,
    occupied_threshold: int = 65,
    free_threshold: int = 25,
    min_occupied_cells: int = 1,
    min_free_fraction: float = 0.5,
) -> NavGrid:
    """Navigation grid from the mapper's int8 occupancy grid `occupancy` (fine_spec.shape).

    The navigation grid shares the mapper's origin; its resolution is k * fine resolution (k as
    coarsen_factor).
    """
    occ = np.asarray(occupancy)
    if occ.shape != fine_spec.shape:
        raise ValueError(f"occupancy shape {occ.shape} does not match the grid spec {fine_spec.shape}")
    k = coarsen_factor(fine_spec.resolution, map_resolution)
    h, w = fine_spec.shape
    H, W = -(-h // k), -(-w // k)
    blocks_x, blocks_y = np.arange(w) // k, np.arange(h) // k  # the k x k block of each column / row
    _, n_free, n_occ = count_classes(np.ascontiguousarray(occ), blocks_x, blocks_y, W, H, occupied_threshold,
                                     free_threshold)
    n_free, n_occ = n_free.reshape(H, W), n_occ.reshape(H, W)
    cells = float(k * k)
    occupied = n_occ >= min_occupied_cells
    free = ~occupied & (n_free >= min_free_fraction * cells)
    unknown = ~occupied & ~free
    spec = GridSpec(fine_spec.origin_x, fine_spec.origin_y, fine_spec.resolution * k, W, H)
    return NavGrid(spec, free, occupied, unknown, (n_free + n_occ) / cells, fine_spec, occ >= occupied_threshold)
