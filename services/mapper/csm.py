"""Correlative scan matching (Olson 2009, "Real-time correlative scan matching"), the wide search of the mapper.

Gauss–Newton (matcher.py) converges only inside the basin of the right answer, about a coarse cell and a few
degrees around the prior. When the prior is not to be trusted (odometry that stalled or jumped) or the fit from
it is poor, the mapper searches a window exhaustively: every yaw in [yaw0 − w_yaw, yaw0 + w_yaw] at a step that
moves the farthest end point by at most one cell, and every whole-cell (x, y) offset within ±w_xy, scoring each
pose by the sum over end points of the map's occupancy probability at the cell it lands in (unknown = 0.5:
neither evidence for nor against). That is Olson's correlation with the occupancy grid as the rasterised
likelihood. It runs on the coarsest level (0.2 m cells by default): the blur of the coarse map is the
"smoothed" lookup table Olson uses for the low-resolution pass, and the best few candidates are refined by
Gauss–Newton on every level (matcher.match), where the finest level decides.

Cost per search: n_yaw · (2 w_xy / r + 1)² · n_points look-ups; ±1 m / ±90° at 0.2 m cells over 180 end points
with a 10 m range is ~160 · 121 · 180 = 3.5 M, a few ms in numba.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def correlate(prob, ox, oy, res, sx, sy, x0, y0, yaws, half_cells):
    """Scores (n_yaw, 2h+1, 2h+1) of the poses (x0 + i res, y0 + j res, yaws[k]), i, j in −h..h: the sum of
    prob at each end point's cell (outside the map: 0.5). sx, sy: end points, sensor frame, m."""
    h_, w_ = prob.shape
    n = sx.shape[0]
    side = 2 * half_cells + 1
    out = np.zeros((yaws.shape[0], side, side))
    ix = np.empty(n, np.int64)
    iy = np.empty(n, np.int64)
    for k in range(yaws.shape[0]):
        c = math.cos(yaws[k])
        s = math.sin(yaws[k])
        for p in range(n):
            px = c * sx[p] - s * sy[p] + x0
            py = s * sx[p] + c * sy[p] + y0
            ix[p] = int(math.floor((px - ox) / res))
            iy[p] = int(math.floor((py - oy) / res))
        for j in range(side):
            dj = j - half_cells
            for i in range(side):
                di = i - half_cells
                acc = 0.0
                for p in range(n):
                    cx = ix[p] + di
                    cy = iy[p] + dj
                    if 0 <= cx < w_ and 0 <= cy < h_:
                        acc += prob[cy, cx]
                    else:
                        acc += 0.5
                out[k, j, i] = acc
    return out


def search(
    prob: np.ndarray,
    origin_x: float,
    origin_y: float,
    res: float,
    sx: np.ndarray,
    sy: np.ndarray,
    centre: np.ndarray,
    window_xy: float,
    window_yaw: float,
    max_points: int = 360,
    n_best: int = 3,
) -> list[np.ndarray]:
    """The n_best poses (x, y, yaw: map frame, m, rad) of the window around `centre` that correlate best,
    at most one per yaw step, best first.

    The end points are thinned to max_points (evenly along the scan) so a 1081-beam scan costs what a
    360-beam one does; the yaw step is res / (the 90th-percentile end-point range), so that a step moves all
    but the farthest tenth of the end points by at most one cell.
    """
    if sx.size == 0:
        return [np.asarray(centre, np.float64).copy()]
    step = max(1, int(math.ceil(sx.size / max_points)))
    px, py = np.ascontiguousarray(sx[::step]), np.ascontiguousarray(sy[::step])
    reach = float(np.percentile(np.hypot(px, py), 90))
    dyaw = res / max(reach, res)
    n_half = int(math.ceil(window_yaw / dyaw))
    yaws = centre[2] + dyaw * np.arange(-n_half, n_half + 1)
    half = int(math.ceil(window_xy / res))
    scores = correlate(prob, origin_x, origin_y, res, px, py, float(centre[0]), float(centre[1]), yaws, half)
    flat = scores.reshape(scores.shape[0], -1)
    best_per_yaw = flat.argmax(axis=1)
    best_score = flat[np.arange(flat.shape[0]), best_per_yaw]
    out: list[np.ndarray] = []
    for k in np.argsort(-best_score):
        # one candidate per basin: skip yaws next to an already chosen one
        if any(abs(yaws[k] - o[2]) <= 1.5 * dyaw for o in out):
            continue
        j, i = divmod(int(best_per_yaw[k]), 2 * half + 1)
        out.append(np.array([centre[0] + (i - half) * res, centre[1] + (j - half) * res, yaws[k]]))
        if len(out) >= n_best:
            break
    return out
