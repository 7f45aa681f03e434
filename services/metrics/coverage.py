"""Map quality against ground truth (ours, beyond the thesis): coverage of the reachable free space, map IoU.

Everything is evaluated on the ground-truth grid (GridSpec at `coverage_resolution`, 0.1 m by default): the
mapper's int8 occupancy grid is first resampled onto it (`resample_map`), then compared cell by cell.

Rules (docs/metrics.md):
- map classes: free ≤ free_threshold %, occupied ≥ occupied_threshold %, −1 unknown (map_server's thresholds);
- a truth cell is mapped *free* when more than `free_majority` of the map cells centred in it are free,
  and mapped *occupied* when at least one of them is occupied; when the map is coarser than the truth grid (no
  map centre inside), the map cell containing the truth cell's centre decides;
- coverage = |reachable ∩ mapped free| / |reachable|, reachable = truth free cells 4-connected to the start;
- free IoU = |reachable ∩ mapped free| / |reachable ∪ mapped free|;
- occupied IoU with a tolerance of r cells: T = truth occupied cells touching the reachable space (the
  obstacle surfaces that can be seen; the inside of a thick wall cannot), P = mapped occupied cells except
  truth occupied cells that cannot be seen (marking those is no error), D_r = dilation by r cells
  (8-neighbourhood): IoU_r = |T ∩ D_r(P)| / (|T| + |P \\ D_r(T)|); r = 0 gives |T ∩ P| / |T ∪ P|.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from quadscout.common.grids import GridSpec, count_classes, occupancy_to_classes


def resample_map(
    map_spec: GridSpec,
    occupancy: np.ndarray,
    target: GridSpec,
    occupied_threshold: int = 65,
    free_threshold: int = 25,
    free_majority: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """(free, occupied) boolean masks on the `target` grid from a map's int8 occupancy (module rules)."""
    occupancy = np.asarray(occupancy)
    if occupancy.shape != map_spec.shape:
        raise ValueError(f"occupancy shape {occupancy.shape} does not match its GridSpec {map_spec.shape}")
    # target cell of each map column / row centre (axis-aligned grids: rows and columns map independently)
    cx, _ = map_spec.cell_to_world(np.arange(map_spec.width), 0)
    _, cy = map_spec.cell_to_world(0, np.arange(map_spec.height))
    tix = np.floor((cx - target.origin_x) / target.resolution).astype(np.int64)
    tiy = np.floor((cy - target.origin_y) / target.resolution).astype(np.int64)
    n_total, n_free, n_occ = count_classes(np.ascontiguousarray(occupancy), tix, tiy, target.width,
                                            target.height, occupied_threshold, free_threshold)
    free = n_free > free_majority * n_total
    occupied = n_occ >= 1

    empty = n_total == 0
    if empty.any():  # the map is coarser than the target here (or does not reach it): look up the cell centre
        iy_t, ix_t = np.divmod(np.flatnonzero(empty), target.width)
        wx, wy = target.cell_to_world(ix_t, iy_t)
        mx, my = map_spec.world_to_cell(wx, wy)
        inside = map_spec.contains(mx, my)
        idx = np.flatnonzero(empty)[inside]
        free_m, occ_m, _ = occupancy_to_classes(occupancy[my[inside], mx[inside]], occupied_threshold,
                                                free_threshold)
        free[idx] = free_m
        occupied[idx] = occ_m
    return free.reshape(target.shape), occupied.reshape(target.shape)


def coverage(reachable: np.ndarray, mapped_free: np.ndarray) -> float:
    """Fraction of the truth reachable free cells the map classifies as free (0..1)."""
    reachable = np.asarray(reachable, dtype=bool)
    n = int(reachable.sum())
    if n == 0:
        raise ValueError("the ground-truth reachable free space is empty")
    return float(np.count_nonzero(reachable & mapped_free)) / n


def _dilate(mask: np.ndarray, cells: int) -> np.ndarray:
    if cells <= 0:
        return mask
    return ndimage.binary_dilation(mask, structure=np.ones((3, 3), bool), iterations=cells)


def visible_obstacles(occupied: np.ndarray, reachable: np.ndarray) -> np.ndarray:
    """Truth occupied cells 8-adjacent to the reachable free space: the obstacle surfaces a sensor can see."""
    return np.asarray(occupied, bool) & _dilate(np.asarray(reachable, bool), 1)


def iou_tolerant(
    truth: np.ndarray, predicted: np.ndarray, tolerance_cells: int = 0, ignore: np.ndarray | None = None
) -> float:
    """IoU_r = |T ∩ D_r(P)| / (|T| + |P' \\ D_r(T)|); NaN when both are empty.

    Every predicted cell can make a hit; predicted cells in `ignore` (P' = P minus them) are just never false
    positives. Why: the truth raster marks a cell occupied when a solid merely touches it, so a wall face that
    lies on a cell boundary puts the truth's surface row one cell outside the face, and the mapper's correct
    face cells land on "hidden" truth cells; dropping them before counting hits scored a perfect map 0.58.
    """
    t = np.asarray(truth, dtype=bool)
    p_all = np.asarray(predicted, dtype=bool)
    p = p_all & ~np.asarray(ignore, dtype=bool) if ignore is not None else p_all
    denom = int(t.sum()) + int(np.count_nonzero(p & ~_dilate(t, tolerance_cells)))
    if denom == 0:
        return float("nan")
    return float(np.count_nonzero(t & _dilate(p_all, tolerance_cells))) / denom


def map_iou(
    truth_occupied: np.ndarray,
    reachable: np.ndarray,
    mapped_free: np.ndarray,
    mapped_occupied: np.ndarray,
    tolerance_cells: int = 1,
) -> dict:
    """{"occupied": IoU_r of the visible obstacle surfaces, "occupied_strict": IoU_0, "free": free IoU}."""
    t_occ = visible_obstacles(truth_occupied, reachable)
    hidden = np.asarray(truth_occupied, bool) & ~t_occ  # truly occupied but unseeable: marking it is no error
    return {
        "occupied": iou_tolerant(t_occ, mapped_occupied, tolerance_cells, hidden),
        "occupied_strict": iou_tolerant(t_occ, mapped_occupied, 0, hidden),
        "free": iou_tolerant(reachable, mapped_free, 0),
        "tolerance_cells": int(tolerance_cells),
    }


def first_reaching(
    values: np.ndarray, x: np.ndarray, thresholds: tuple[float, ...]
) -> dict[str, float | None]:
    """For each threshold, x at the first sample whose value ≥ threshold (None if never); keys like "0.9"."""
    values = np.asarray(values, dtype=float)
    x = np.asarray(x, dtype=float)
    out: dict[str, float | None] = {}
    for thr in thresholds:
        hit = np.flatnonzero(values >= thr)
        out[f"{thr:g}"] = float(x[hit[0]]) if len(hit) else None
    return out
