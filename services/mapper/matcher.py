"""Hector SLAM scan matching (Kohlbrecher et al. 2011): Gauss-Newton on (x, y, yaw) against the bilinearly
interpolated occupancy map, coarse to fine.

Map coordinates: a level with origin o and cell size r has cell (i, j) centred at o + (i + 0.5, j + 0.5) r, so
a world point P has continuous cell coordinates u = (P - o) / r - 0.5 with cell centres at integers. With i =
floor(u_x), j = floor(u_y), a = u_x - i, b = u_y - j and the four neighbours M00 = M[j, i], M10 = M[j, i+1],
M01 = M[j+1, i], M11 = M[j+1, i+1] (arrays are [iy, ix]):

    M(P)      = (1-b) [(1-a) M00 + a M10] + b [(1-a) M01 + a M11]
    dM/dP_x   = [(1-b) (M10 - M00) + b (M11 - M01)] / r
    dM/dP_y   = [(1-a) (M01 - M00) + a (M11 - M10)] / r

(the exact derivative of the bilinear form; hector_mapping's interpMapValueWithDerivatives weights the
differences with the wrong factors). An end point s (sensor frame, m) lands at S(xi) = R(yaw) s + (x, y), and

    dS/dxi = [[1, 0, -sin(yaw) s_x - cos(yaw) s_y],
              [0, 1,  cos(yaw) s_x - sin(yaw) s_y]].

Minimising sum_i [1 - M(S_i(xi))]^2 one Gauss-Newton step is
    H = sum J_i^T J_i,  g = sum J_i^T (1 - M(S_i)),  dxi = H^-1 g,   J_i = grad M(S_i) dS_i/dxi.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, fastmath=True)
def interp_with_gradient(prob, ox, oy, res, px, py):
    """(M, dM/dx, dM/dy, inside) of the map at world point (px, py) (m); (0, 0, 0, False) outside."""
    h, w = prob.shape
    ux = (px - ox) / res - 0.5
    uy = (py - oy) / res - 0.5
    i = int(math.floor(ux))
    j = int(math.floor(uy))
    if i < 0 or j < 0 or i >= w - 1 or j >= h - 1:
        return 0.0, 0.0, 0.0, False
    a = ux - i
    b = uy - j
    m00 = prob[j, i]
    m10 = prob[j, i + 1]
    m01 = prob[j + 1, i]
    m11 = prob[j + 1, i + 1]
    m = (1.0 - b) * ((1.0 - a) * m00 + a * m10) + b * ((1.0 - a) * m01 + a * m11)
    gx = ((1.0 - b) * (m10 - m00) + b * (m11 - m01)) / res
    gy = ((1.0 - a) * (m01 - m00) + a * (m11 - m10)) / res
    return m, gx, gy, True


@numba.njit(cache=True, nogil=True)
def map_at_end_point(prob, ox, oy, res, c, s, ex, ey, x, y):
    """interp_with_gradient at a scan end point (ex, ey) (m, level frame) put at the pose (x, y) (m) with
    heading cos c, sin s: (M, dM/dx, dM/dy, inside) there (M(S_i) of the module's equations)."""
    px = c * ex - s * ey + x
    py = s * ex + c * ey + y
    return interp_with_gradient(prob, ox, oy, res, px, py)


@numba.njit(cache=True, nogil=True, fastmath=True)
def normal_equations(prob, ox, oy, res, sx, sy, x, y, yaw):
    """H (3x3), g (3), sum of squared residuals, count of end points in the map, at pose (x, y, yaw)."""
    H = np.zeros((3, 3))
    g = np.zeros(3)
    c = math.cos(yaw)
    s = math.sin(yaw)
    ssq = 0.0
    n = 0
    for k in range(sx.shape[0]):
        # map_at_end_point written out: under fastmath the compiled sums depend on the loop's body, and with
        # the call they differ in the last bits (H by ~1e-11), which is enough for a flight to differ
        px = c * sx[k] - s * sy[k] + x
        py = s * sx[k] + c * sy[k] + y
        m, gx, gy, inside = interp_with_gradient(prob, ox, oy, res, px, py)
        if not inside:
            continue
        r = 1.0 - m
        jr = gx * (-s * sx[k] - c * sy[k]) + gy * (c * sx[k] - s * sy[k])
        g[0] += gx * r
        g[1] += gy * r
        g[2] += jr * r
        H[0, 0] += gx * gx
        H[0, 1] += gx * gy
        H[0, 2] += gx * jr
        H[1, 1] += gy * gy
        H[1, 2] += gy * jr
        H[2, 2] += jr * jr
        ssq += r * r
        n += 1
    H[1, 0] = H[0, 1]
    H[2, 0] = H[0, 2]
    H[2, 1] = H[1, 2]
    return H, g, ssq, n


@numba.njit(cache=True, nogil=True)
def _solve3(H, g):
    """H^-1 g for a symmetric 3x3 H (cofactors); zeros if H is singular."""
    a, b, c = H[0, 0], H[0, 1], H[0, 2]
    d, e, f = H[1, 1], H[1, 2], H[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    out = np.zeros(3)
    if abs(det) < 1e-12:
        return out, False
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    out[0] = (c00 * g[0] + c01 * g[1] + c02 * g[2]) / det
    out[1] = (c01 * g[0] + c11 * g[1] + c12 * g[2]) / det
    out[2] = (c02 * g[0] + c12 * g[1] + c22 * g[2]) / det
    return out, True


@numba.njit(cache=True, nogil=True)
def match_level(prob, ox, oy, res, sx, sy, pose, iterations, max_step, max_rot, prior, w_xy, w_yaw):
    """Gauss-Newton iterations on one level from `pose` (x, y, yaw); returns (pose, H, ssq, n) at the result.

    With w_xy, w_yaw > 0 the cost gets the motion prior's term n (w_xy |t - t_prior|^2 + w_yaw (yaw -
    yaw_prior)^2) (n: end points in the map), which only matters along directions the scan leaves
    unconstrained (a corridor).
    """
    x, y, yaw = pose[0], pose[1], pose[2]
    for _ in range(iterations):
        H, g, ssq, n = normal_equations(prob, ox, oy, res, sx, sy, x, y, yaw)
        if n < 3:
            break
        if w_xy > 0.0 or w_yaw > 0.0:
            H[0, 0] += n * w_xy
            H[1, 1] += n * w_xy
            H[2, 2] += n * w_yaw
            g[0] += n * w_xy * (prior[0] - x)
            g[1] += n * w_xy * (prior[1] - y)
            dyaw = (prior[2] - yaw + math.pi) % (2.0 * math.pi) - math.pi
            g[2] += n * w_yaw * dyaw
        d, ok = _solve3(H, g)
        if not ok:
            break
        # a step is bounded so that a degenerate direction cannot throw the pose away
        t = math.hypot(d[0], d[1])
        if t > max_step:
            d[0] *= max_step / t
            d[1] *= max_step / t
        if d[2] > max_rot:
            d[2] = max_rot
        elif d[2] < -max_rot:
            d[2] = -max_rot
        x += d[0]
        y += d[1]
        yaw += d[2]
        if t < 1e-4 * res and abs(d[2]) < 1e-5:
            break  # converged
    H, g, ssq, n = normal_equations(prob, ox, oy, res, sx, sy, x, y, yaw)
    out = np.empty(3)
    out[0] = x
    out[1] = y
    out[2] = yaw
    return out, H, ssq, n


def match(
    levels: list[tuple[np.ndarray, float, float, float]],
    sx: np.ndarray,
    sy: np.ndarray,
    prior: np.ndarray,
    iterations_coarse: int = 3,
    iterations_fine: int = 5,
    max_step: float = 0.5,
    max_rot: float = 0.2,
    w_xy: float = 0.0,
    w_yaw: float = 0.0,
    verify: bool = True,
) -> tuple[np.ndarray, np.ndarray, float, int, bool]:
    """Coarse-to-fine match of end points (sx, sy: sensor frame, m) from `prior` (x, y, yaw in the map frame).

    levels: (prob, origin_x, origin_y, resolution), finest first. w_xy (1/m^2), w_yaw (1/rad^2): the motion
    prior's weights per end point (see match_level). Returns (pose, H, ssq, n, ambiguous) on the finest level:
    the Gauss-Newton Hessian H (m and rad, scan term only) at the pose, the sum of squared residuals, the
    count of end points used, and whether the restarts disagreed.
    """
    prior = np.asarray(prior, np.float64).copy()
    m = sx.shape[0]
    cands = []
    # Coarse to fine from the coarsest level; with verify, also from each finer level (down to the finest
    # alone). The coarse levels widen the basin but can pull a good prior into a wrong one (0.2 m cells
    # blur two parallel walls into one): keep the candidate that fits the finest map best, an end point
    # outside the map counting as unknown (residual 0.5). Without these restarts Intel scores 0.099 m / 0.69°.
    starts = range(len(levels) - 1, -1, -1) if verify else (len(levels) - 1,)
    for top in starts:
        pose = prior
        for k in range(top, -1, -1):
            prob, ox, oy, res = levels[k]
            it = iterations_fine if k == 0 else iterations_coarse
            pose, H, ssq, n = match_level(
                prob, ox, oy, res, sx, sy, pose, it, max_step, max_rot, prior, w_xy, w_yaw
            )
        cands.append((ssq + 0.25 * (m - n), pose, H, ssq, n))
    best = min(cands, key=lambda c: c[0])
    # ambiguous: another start ends elsewhere (over 2 finest cells or 0.02 rad away) with a fit as good
    # (within 5 %). Diagnostic only: not writing the map after such scans did not help on Intel (measured).
    res0 = levels[0][3]
    ambiguous = any(
        c[0] <= 1.05 * best[0]
        and (
            math.hypot(c[1][0] - best[1][0], c[1][1] - best[1][1]) > 2 * res0
            or abs(c[1][2] - best[1][2]) > 0.02
        )
        for c in cands
    )
    return best[1], best[2], best[3], best[4], ambiguous


@numba.njit(cache=True, nogil=True)
def fit_counts(prob, ox, oy, res, sx, sy, x, y, yaw):
    """(inside, on_occupied, on_free) end-point counts at pose (x, y, yaw) on one level: end points inside
    the map, those whose interpolated M is above 0.5 (on a cell seen occupied more often than free) and those
    below 0.5 (on a cell the map has seen free: a beam ending there contradicts it). Unknown cells (0.5)
    count as neither."""
    c = math.cos(yaw)
    s = math.sin(yaw)
    n_in = 0
    n_occ = 0
    n_free = 0
    for k in range(sx.shape[0]):
        m, _, _, inside = map_at_end_point(prob, ox, oy, res, c, s, sx[k], sy[k], x, y)
        if not inside:
            continue
        n_in += 1
        if m > 0.5 + 1e-3:
            n_occ += 1
        elif m < 0.5 - 1e-3:
            n_free += 1
    return n_in, n_occ, n_free
