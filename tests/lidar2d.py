"""A hand-made 2D LIDAR for the mapper's tests and benchmark: ranges from a pose to line segments."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Segment = tuple[tuple[float, float], tuple[float, float]]


def segment_ranges(pose, angles: np.ndarray, segments: Sequence[Segment], range_max: float = 30.0) -> np.ndarray:
    """Ranges (m, +inf for no return within range_max) of beams at `angles` (rad, sensor frame) from `pose`
    (x, y, yaw; m, rad, world frame) to the nearest of the segments ((x1, y1), (x2, y2)) (m, world frame)."""
    x, y, th = pose
    out = np.full(angles.size, np.inf)
    dx = np.cos(angles + th)
    dy = np.sin(angles + th)
    for (ax, ay), (bx, by) in segments:
        ex, ey = bx - ax, by - ay
        den = dx * (-ey) + dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((ax - x) * (-ey) + (ay - y) * ex) / den
            u = (dx * (ay - y) - dy * (ax - x)) / den
        hit = (t > 0) & (u >= 0) & (u <= 1) & (t < range_max)
        out = np.where(hit & (t < out), t, out)
    return out
