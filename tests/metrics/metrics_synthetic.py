"""Hand-made worlds, trajectories and maps for the metrics tests (no common.world needed)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from quadscout.common.grids import GridSpec
from quadscout.services.metrics.accumulator import TruthGrids


def room_truth(resolution: float = 0.1) -> TruthGrids:
    """A 10 m × 8 m room: walls 0.2 m thick on the border (inside [0, 10] × [0, 8]) and a 1 m × 1 m box at
    (4..5, 3..4). Reachable = the free cells 4-connected to (1, 1)."""
    spec = GridSpec(0.0, 0.0, resolution, int(round(10 / resolution)), int(round(8 / resolution)))
    x, y = spec.cell_to_world(*np.meshgrid(np.arange(spec.width), np.arange(spec.height)))
    occ = (x < 0.2) | (x > 9.8) | (y < 0.2) | (y > 7.8)
    occ |= (x > 4.0) & (x < 5.0) & (y > 3.0) & (y < 4.0)
    labels, _ = ndimage.label(~occ)
    ix, iy = spec.world_to_cell(1.0, 1.0)
    reachable = labels == labels[iy, ix]
    return TruthGrids(spec, occ, reachable, floor_area=9.6 * 7.6, bounds=(0.0, 0.0, 10.0, 8.0))


def reveal_map(
    truth: TruthGrids, points: np.ndarray, radius: float, map_res: float = 0.05
) -> tuple[GridSpec, np.ndarray]:
    """A perfect mapper's int8 grid (0 free, 100 occupied, −1 unknown): every truth cell within `radius` of a
    visited point is known (no occlusion), on a finer grid with a 1 m margin around the room."""
    spec = GridSpec(-1.0, -1.0, map_res, int(round(12 / map_res)), int(round(10 / map_res)))
    x, y = spec.cell_to_world(*np.meshgrid(np.arange(spec.width), np.arange(spec.height)))
    known = np.zeros(spec.shape, bool)
    for px, py in np.asarray(points, float).reshape(-1, 2):
        known |= (x - px) ** 2 + (y - py) ** 2 <= radius**2
    tix, tiy = truth.spec.world_to_cell(x, y)
    inside = truth.spec.contains(tix, tiy)
    occ = np.ones(spec.shape, bool)  # outside the truth grid: solid
    occ[inside] = truth.occupied[tiy[inside], tix[inside]]
    grid = np.where(occ, 100, 0).astype(np.int8)
    grid[~known] = -1
    return spec, grid


def lawnmower(n: int = 2000) -> np.ndarray:
    """An (n, 2) path over the room avoiding the box: a loop near the walls and a pass through the middle."""
    corners = np.array(
        [[1, 1], [9, 1], [9, 7], [1, 7], [1, 2], [3, 2], [3, 5.5], [7, 5.5], [7, 2], [1, 1]], float
    )
    seg = np.hypot(*np.diff(corners, axis=0).T)
    s = np.linspace(0, seg.sum(), n)
    cum = np.concatenate(([0], np.cumsum(seg)))
    return np.column_stack([np.interp(s, cum, corners[:, 0]), np.interp(s, cum, corners[:, 1])])
