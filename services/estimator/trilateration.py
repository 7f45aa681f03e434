"""Weighted least-squares trilateration (thesis eq. 3.43, §4.1.2.4).

Each range r_i to anchor a_i is one sphere (x - x_i)^2 + (y - y_i)^2 + (z - z_i)^2 = R_i^2 (eq. 3.43). With
three anchors placed near one height the vertical coordinate is barely determined (the spheres cut each other
at a grazing angle), so by default the fix is solved in 2D with z given (the filter's altitude, from the
sonar): the horizontal range is rho_i^2 = r_i^2 - (z - z_i)^2.

Solution: a linear start (eq. 3.43 minus the first sphere gives linear equations in the position), then
Gauss-Newton on the weighted range residuals e_i = r_i - |p - a_i|:

    (J^T W J) dp = J^T W e,     J_i = (p - a_i)^T / |p - a_i|

The thesis weighs nearer anchors more ("a weight proportional to distance to the related anchor, to gather
reliable information"); we use w_i = 1 / r_i^k (k = ``weight_power``). Those weights are a heuristic, so the
covariance is the sandwich form, correct for any weights given the range noise model
sigma_i^2 = sigma0^2 + (sigma_per_m * r_i)^2:

    A = (J^T W J)^-1 J^T W,     Cov(p) = A diag(sigma_i^2) A^T

With more ranges than unknowns the fix tests its own residual, chi2 = sum e_i^2 / sigma_i^2 against
chi2.ppf(prob, N - n), and drops the worst range (largest |e_i| / sigma_i) while the test fails and at least
one degree of freedom would remain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2


@dataclass
class UwbFix:
    """A trilateration result, world ENU frame.

    position: (3,) m; z is the given altitude when ``dim == 2``.
    cov: (dim, dim) covariance of the solved coordinates (x, y) or (x, y, z), m^2.
    used: (N,) bool, which of the input ranges the solution kept.
    chi2: the residual sum of squares normalised by the range variances; dof = used ranges - dim.
    ok: the residual test passed (or could not be run, dof == 0) and the geometry was well conditioned.
    """

    position: np.ndarray
    cov: np.ndarray
    used: np.ndarray
    chi2: float
    dof: int
    ok: bool

    @property
    def dim(self) -> int:
        return self.cov.shape[0]


_CHI2_CACHE: dict[tuple[float, int], float] = {}


def chi2_threshold(prob: float, dof: int) -> float:
    key = (prob, dof)
    if key not in _CHI2_CACHE:
        _CHI2_CACHE[key] = float(chi2.ppf(prob, dof))
    return _CHI2_CACHE[key]


def range_sigma(ranges: np.ndarray, sigma0: float, sigma_per_m: float) -> np.ndarray:
    """Range noise std (m) for each range (m): sqrt(sigma0^2 + (sigma_per_m * r)^2)."""
    return np.sqrt(sigma0 * sigma0 + (sigma_per_m * ranges) ** 2)


def _inv_small(N: np.ndarray, max_cond: float = 1e8) -> np.ndarray | None:
    """Inverse of a 2x2 or 3x3 symmetric positive definite matrix; None if (nearly) singular.

    Written out because numpy's generic routines cost ~20 us each on matrices this small. The test
    det >= trace^n / max_cond is a cheap stand-in for the condition number (lambda_min ~ det / trace^(n-1)).
    """
    tr = N[0, 0] + N[1, 1] + (N[2, 2] if N.shape[0] == 3 else 0.0)
    if N.shape[0] == 2:
        det = N[0, 0] * N[1, 1] - N[0, 1] * N[1, 0]
        if not (tr > 0.0 and det * max_cond > tr * tr):
            return None
        return np.array([[N[1, 1], -N[0, 1]], [-N[1, 0], N[0, 0]]]) / det
    det = float(np.linalg.det(N))
    if not (tr > 0.0 and det * max_cond > tr**3):
        return None
    return np.linalg.inv(N)


def _linear_start(anchors: np.ndarray, ranges: np.ndarray) -> np.ndarray | None:
    """Eq. 3.43 for i minus i = 0: 2 (a_i - a_0) . p = r_0^2 - r_i^2 + |a_i|^2 - |a_0|^2 (least squares)."""
    A = 2.0 * (anchors[1:] - anchors[0])
    b = ranges[0] ** 2 - ranges[1:] ** 2 + np.sum(anchors[1:] ** 2, axis=1) - np.sum(anchors[0] ** 2)
    Ni = _inv_small(A.T @ A)
    return None if Ni is None else Ni @ (A.T @ b)


def trilaterate(
    anchors: np.ndarray,
    ranges: np.ndarray,
    sigma0: float = 0.1,
    sigma_per_m: float = 0.0,
    weight_power: float = 1.0,
    z_fixed: float | None = None,
    iterations: int = 8,
    residual_prob: float = 0.999,
) -> UwbFix | None:
    """Weighted least-squares position from ranges (m) to anchors (N x 3, world, m).

    z_fixed: solve in 2D with this altitude (m); None solves x, y, z (needs >= 4 anchors off one plane).
    Returns None when there are too few ranges or the geometry is degenerate.
    """
    anchors = np.asarray(anchors, dtype=float).reshape(-1, 3)
    ranges = np.asarray(ranges, dtype=float).ravel()
    n = 2 if z_fixed is not None else 3
    keep = np.ones(len(ranges), dtype=bool)
    while True:
        fix = _solve(anchors, ranges, keep, sigma0, sigma_per_m, weight_power, z_fixed, iterations)
        if fix is None:
            return None
        if fix.dof == 0:
            return fix
        thr = chi2_threshold(residual_prob, fix.dof)
        if fix.chi2 <= thr:
            return fix
        if fix.dof < 2:  # dropping one would leave an exact (untestable, possibly ambiguous) solution
            fix.ok = False
            return fix
        # drop the worst-fitting range and solve again
        idx = np.flatnonzero(keep)
        sig = range_sigma(ranges[idx], sigma0, sigma_per_m)
        res = ranges[idx] - np.linalg.norm(_full(fix.position, n, z_fixed) - anchors[idx], axis=1)
        keep[idx[int(np.argmax(np.abs(res) / sig))]] = False


def _full(p: np.ndarray, n: int, z_fixed: float | None) -> np.ndarray:
    return p if n == 3 else np.array([p[0], p[1], z_fixed])


def _solve(anchors, ranges, keep, sigma0, sigma_per_m, weight_power, z_fixed, iterations) -> UwbFix | None:
    a = anchors[keep]
    r = ranges[keep]
    n = 2 if z_fixed is not None else 3
    if len(r) < n + 1:  # 2 circles (or 3 spheres) meet in two points: ambiguous
        return None
    if n == 2:
        rho = np.sqrt(np.maximum(r * r - (z_fixed - a[:, 2]) ** 2, 1e-6))
        p = _linear_start(a[:, :2], rho)
        ah = a[:, :2]
        dz2 = (z_fixed - a[:, 2]) ** 2
    else:
        p = _linear_start(a, r)
        ah = a
        dz2 = 0.0
    if p is None or not np.all(np.isfinite(p)):
        return None
    sig = range_sigma(r, sigma0, sigma_per_m)
    w = 1.0 / np.maximum(r, 0.1) ** weight_power
    for it in range(iterations + 1):
        d = p - ah
        dist = np.sqrt(np.maximum(np.sum(d * d, axis=1) + dz2, 1e-12))
        J = d / dist[:, None]
        e = r - dist
        JtW = J.T * w
        Ni = _inv_small(JtW @ J)
        if Ni is None:
            return None
        if it == iterations:
            break
        step = Ni @ (JtW @ e)
        p = p + step
        if step @ step < 1e-8:  # 0.1 mm
            iterations = it + 1  # one more pass evaluates J and e at the converged point
    A = Ni @ JtW
    cov = (A * sig**2) @ A.T
    chi = float(np.sum((e / sig) ** 2))
    pos = _full(p, n, z_fixed).astype(float)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(cov))):
        return None
    return UwbFix(position=pos, cov=0.5 * (cov + cov.T), used=keep.copy(), chi2=chi, dof=len(r) - n, ok=True)
