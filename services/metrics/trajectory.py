"""Metrics of the flown trajectory (truth): distance d, effective distance P_d, time t, stops, clearance.

Thesis §4.2.2.1–4.2.2.3: d is the distance the robot travelled (m), P_d = d / A with A the floor area
(eq. 4.1), t the time the mapping took (s). Positions are world ENU metres, stamps sim seconds.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from quadscout.common.grids import GridSpec


def path_length(xy: np.ndarray) -> float:
    """Horizontal length (m) of a polyline of (N, 2) world points: sum of |p_k+1 − p_k|."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) < 2:
        return 0.0
    return float(np.sum(np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))))


def cumulative_distance(xy: np.ndarray) -> np.ndarray:
    """Distance flown (m) up to each sample of an (N, 2) polyline; starts at 0."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return np.zeros(0)
    steps = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    return np.concatenate(([0.0], np.cumsum(steps)))


def effective_distance(d: float, floor_area: float) -> float:
    """P_d = d / A (1/m), thesis eq. 4.1."""
    if floor_area <= 0.0:
        raise ValueError(f"floor area must be > 0 m², got {floor_area}")
    return d / floor_area


def takeoff_index(z: np.ndarray, height: float = 0.1) -> int | None:
    """Index of take-off: the first sample more than `height` (m) above the first sample's z (resting height).

    The same rule for every algorithm; None if the vehicle never left the floor.
    """
    z = np.asarray(z, dtype=float)
    if len(z) == 0:
        return None
    above = np.flatnonzero(z > z[0] + height)
    return int(above[0]) if len(above) else None


def detect_stops(
    stamps: np.ndarray, xy: np.ndarray, speed_max: float = 0.1, min_duration: float = 2.0
) -> list[dict]:
    """Where the vehicle stopped: maximal runs of samples with horizontal speed < speed_max (m/s) lasting at
    least min_duration (s). Each stop is {"x", "y" (the run's mean position, m), "start", "end" (stamps, s)}.
    """
    t = np.asarray(stamps, dtype=float)
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(t) < 2:
        return []
    dt = np.diff(t)
    step = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.where(dt > 0, step / np.where(dt > 0, dt, 1.0), 0.0)
    slow = speed < speed_max  # segment k joins samples k and k+1
    stops = []
    k, n = 0, len(slow)
    while k < n:
        if not slow[k]:
            k += 1
            continue
        j = k
        while j < n and slow[j]:
            j += 1
        # segments k..j-1 are slow: samples k..j
        if t[j] - t[k] >= min_duration:
            seg = xy[k : j + 1]
            stops.append(
                {
                    "x": float(seg[:, 0].mean()),
                    "y": float(seg[:, 1].mean()),
                    "start": float(t[k]),
                    "end": float(t[j]),
                }
            )
        k = j
    return stops


def clearance_field(spec: GridSpec, occupied: np.ndarray) -> np.ndarray:
    """Distance (m) from each cell centre to the nearest obstacle surface, from a bool (height, width) grid.

    Euclidean distance transform between cell centres (scipy.ndimage) minus half a cell: an occupied cell's
    centre lies up to half a cell inside the obstacle. Occupied cells get 0. The error is within a cell:
    ±res/√2 for a grid of cells whose centre is in a solid, down to −res for one of cells that touch one.
    """
    occupied = np.asarray(occupied, dtype=bool)
    if not occupied.any():
        return np.full(occupied.shape, np.inf)
    d = ndimage.distance_transform_edt(~occupied) * spec.resolution
    return np.where(occupied, 0.0, np.maximum(d - 0.5 * spec.resolution, 0.0))


def sample_field(spec: GridSpec, field: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a per-cell field (values at cell centres) at (N, 2) points; edges clamp."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    fx = (xy[:, 0] - spec.origin_x) / spec.resolution - 0.5
    fy = (xy[:, 1] - spec.origin_y) / spec.resolution - 0.5
    fx = np.clip(fx, 0.0, spec.width - 1.0)
    fy = np.clip(fy, 0.0, spec.height - 1.0)
    x0 = (
        np.minimum(np.floor(fx).astype(np.int64), spec.width - 2)
        if spec.width > 1
        else np.zeros(len(fx), np.int64)
    )
    y0 = (
        np.minimum(np.floor(fy).astype(np.int64), spec.height - 2)
        if spec.height > 1
        else np.zeros(len(fy), np.int64)
    )
    x1 = np.minimum(x0 + 1, spec.width - 1)
    y1 = np.minimum(y0 + 1, spec.height - 1)
    ax, ay = fx - x0, fy - y0
    f = np.asarray(field, dtype=float)
    top = f[y0, x0] * (1 - ax) + f[y0, x1] * ax
    bot = f[y1, x0] * (1 - ax) + f[y1, x1] * ax
    return top * (1 - ay) + bot * ay


def min_clearance(spec: GridSpec, occupied: np.ndarray, xy: np.ndarray) -> float:
    """Smallest horizontal distance (m) from the trajectory (vehicle centre) to any truth obstacle."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return float("nan")
    if not np.asarray(occupied).any():
        return float("inf")
    return float(np.min(sample_field(spec, clearance_field(spec, occupied), xy)))
