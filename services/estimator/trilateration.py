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

The solver is one numba kernel (numpy's per-call overhead made the ~100 tiny array operations cost 64 us;
the kernel takes ~19 us). It is compiled on first use (~8 s on a cold cache, then cached on disk): call
``warm_up()`` at service start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import special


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
    residual: float = 0.0  # RMS of the used ranges' residuals r_i - |p - a_i| (m)

    @property
    def dim(self) -> int:
        return self.cov.shape[0]


_CHI2_CACHE: dict[tuple[float, int], float] = {}


def chi2_threshold(prob: float, dof: int) -> float:
    """chi2.ppf(prob, dof), computed as scipy.stats computes it (2 * gammaincinv(dof / 2, prob), the same float)
    without importing scipy.stats: that import alone is a second of the estimator's start-up."""
    key = (prob, dof)
    if key not in _CHI2_CACHE:
        _CHI2_CACHE[key] = float(2.0 * special.gammaincinv(dof / 2, prob))
    return _CHI2_CACHE[key]


def range_sigma(ranges: np.ndarray, sigma0: float, sigma_per_m: float) -> np.ndarray:
    """Range noise std (m) for each range (m): sqrt(sigma0^2 + (sigma_per_m * r)^2)."""
    return np.sqrt(sigma0 * sigma0 + (sigma_per_m * ranges) ** 2)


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
    keep = np.ones(len(ranges), dtype=bool)
    while True:
        fix = _solve(anchors, ranges, keep, sigma0, sigma_per_m, weight_power, z_fixed, iterations)
        if fix is None:
            return None
        fix, normalised = fix
        if fix.dof == 0:
            return fix
        thr = chi2_threshold(residual_prob, fix.dof)
        if fix.chi2 <= thr:
            return fix
        if fix.dof < 2:  # dropping one would leave an exact (untestable, possibly ambiguous) solution
            fix.ok = False
            return fix
        # drop the worst-fitting range (largest |e_i| / sigma_i) and solve again
        keep[np.flatnonzero(keep)[int(np.argmax(np.abs(normalised)))]] = False


@njit(cache=True)
def _inv_nb(N, max_cond):
    """Inverse of a 2x2 / 3x3 symmetric positive definite matrix (adjugate); ok False if near singular."""
    n = N.shape[0]
    out = np.zeros((n, n))
    if n == 2:
        tr = N[0, 0] + N[1, 1]
        det = N[0, 0] * N[1, 1] - N[0, 1] * N[1, 0]
        if not (tr > 0.0 and det * max_cond > tr * tr):
            return out, False
        out[0, 0], out[0, 1] = N[1, 1] / det, -N[0, 1] / det
        out[1, 0], out[1, 1] = -N[1, 0] / det, N[0, 0] / det
        return out, True
    tr = N[0, 0] + N[1, 1] + N[2, 2]
    c00 = N[1, 1] * N[2, 2] - N[1, 2] * N[2, 1]
    c01 = N[1, 2] * N[2, 0] - N[1, 0] * N[2, 2]
    c02 = N[1, 0] * N[2, 1] - N[1, 1] * N[2, 0]
    det = N[0, 0] * c00 + N[0, 1] * c01 + N[0, 2] * c02
    if not (tr > 0.0 and det * max_cond > tr * tr * tr):
        return out, False
    out[0, 0], out[1, 0], out[2, 0] = c00 / det, c01 / det, c02 / det
    out[0, 1] = (N[0, 2] * N[2, 1] - N[0, 1] * N[2, 2]) / det
    out[1, 1] = (N[0, 0] * N[2, 2] - N[0, 2] * N[2, 0]) / det
    out[2, 1] = (N[0, 1] * N[2, 0] - N[0, 0] * N[2, 1]) / det
    out[0, 2] = (N[0, 1] * N[1, 2] - N[0, 2] * N[1, 1]) / det
    out[1, 2] = (N[0, 2] * N[1, 0] - N[0, 0] * N[1, 2]) / det
    out[2, 2] = (N[0, 0] * N[1, 1] - N[0, 1] * N[1, 0]) / det
    return out, True


@njit(cache=True)
def _wls_kernel(ah, dz2, r, sigma0, sigma_per_m, weight_power, iterations):
    """Linear start + Gauss-Newton + sandwich covariance (the algorithm of the module docstring).

    ah: (N, n) anchor coordinates that are solved for; dz2: (N,) squared offsets of the fixed coordinate
    (zeros in 3D); r: (N,) ranges (m). Returns (p, cov, chi2, e_i / sigma_i, RMS of e_i, ok).
    """
    m, n = ah.shape
    sig2 = np.empty(m)
    w = np.empty(m)
    for i in range(m):  # range_sigma(r)^2 and the weights, here to spare two numpy calls per solve
        sig2[i] = sigma0 * sigma0 + (sigma_per_m * r[i]) ** 2
        w[i] = 1.0 / max(r[i], 0.1) ** weight_power
    p = np.zeros(n)
    cov = np.zeros((n, n))
    # linear start: 2 (a_i - a_0) . p = rho_0^2 - rho_i^2 + |a_i|^2 - |a_0|^2, rho^2 = r^2 - dz2
    AtA = np.zeros((n, n))
    Atb = np.zeros(n)
    a0sq = 0.0
    for j in range(n):
        a0sq += ah[0, j] * ah[0, j]
    rho0 = r[0] * r[0] - dz2[0]
    for i in range(1, m):
        aisq = 0.0
        for j in range(n):
            aisq += ah[i, j] * ah[i, j]
        b = rho0 - (r[i] * r[i] - dz2[i]) + aisq - a0sq
        for j in range(n):
            aj = 2.0 * (ah[i, j] - ah[0, j])
            Atb[j] += aj * b
            for k in range(n):
                AtA[j, k] += aj * 2.0 * (ah[i, k] - ah[0, k])
    Ni, ok = _inv_nb(AtA, 1e8)
    normalised = np.zeros(m)
    if not ok:
        return p, cov, 0.0, normalised, 0.0, False
    p = Ni @ Atb
    J = np.zeros((m, n))
    e = np.zeros(m)
    for it in range(iterations + 1):
        N = np.zeros((n, n))
        g = np.zeros(n)
        for i in range(m):
            d2 = dz2[i]
            for j in range(n):
                d2 += (p[j] - ah[i, j]) ** 2
            dist = np.sqrt(max(d2, 1e-12))
            e[i] = r[i] - dist
            for j in range(n):
                J[i, j] = (p[j] - ah[i, j]) / dist
            for j in range(n):
                g[j] += w[i] * J[i, j] * e[i]
                for k in range(n):
                    N[j, k] += w[i] * J[i, j] * J[i, k]
        Ni, ok = _inv_nb(N, 1e8)
        if not ok:
            return p, cov, 0.0, normalised, 0.0, False
        if it == iterations:
            break
        step = Ni @ g
        p = p + step
        if step @ step < 1e-8:  # 0.1 mm: one more pass evaluates J and e at the converged point
            iterations = it + 1
    # sandwich covariance: A = N^-1 J^T W, Cov = A diag(sig2) A^T
    chi = 0.0
    sq = 0.0
    for i in range(m):
        chi += e[i] * e[i] / sig2[i]
        sq += e[i] * e[i]
        normalised[i] = e[i] / np.sqrt(sig2[i])
        Ai = Ni @ (J[i] * w[i])
        for j in range(n):
            for k in range(n):
                cov[j, k] += Ai[j] * Ai[k] * sig2[i]
    for j in range(n):  # symmetric by construction up to rounding
        for k in range(j):
            cov[j, k] = cov[k, j] = 0.5 * (cov[j, k] + cov[k, j])
    ok = np.isfinite(chi)
    for j in range(n):
        ok = ok and np.isfinite(p[j])
        for k in range(n):
            ok = ok and np.isfinite(cov[j, k])
    return p, cov, chi, normalised, np.sqrt(sq / m), ok


def _solve(anchors, ranges, keep, sigma0, sigma_per_m, weight_power, z_fixed,
           iterations) -> tuple[UwbFix, np.ndarray] | None:
    """One weighted least-squares solve of the kept ranges: the fix and each range's e_i / sigma_i."""
    a = anchors[keep]
    r = ranges[keep]
    n = 2 if z_fixed is not None else 3
    if len(r) < n + 1:  # 2 circles (or 3 spheres) meet in two points: ambiguous
        return None
    if n == 2:
        ah = np.ascontiguousarray(a[:, :2])
        dz2 = (z_fixed - a[:, 2]) ** 2
    else:
        ah = np.ascontiguousarray(a)
        dz2 = np.zeros(len(r))
    p, cov, chi, normalised, rms, ok = _wls_kernel(ah, dz2, r, sigma0, sigma_per_m, weight_power, int(iterations))
    if not ok:
        return None
    pos = p if n == 3 else np.array([p[0], p[1], z_fixed])
    return UwbFix(position=pos, cov=cov, used=keep.copy(), chi2=float(chi), dof=len(r) - n, ok=True,
                  residual=float(rms)), normalised


def warm_up() -> tuple[UwbFix | None, UwbFix | None]:
    """Compile (or load from the on-disk cache) the numba kernels, for both 2D and 3D fixes; returns the two
    fixes of its exact test geometry (the tag at (2, 2, 1) m), so a caller can see that they ran."""
    a = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 1.0], [0.0, 5.0, 2.0], [5.0, 5.0, 0.5]])
    r = np.linalg.norm(a - np.array([2.0, 2.0, 1.0]), axis=1)
    return trilaterate(a, r, z_fixed=1.0), trilaterate(a, r, z_fixed=None)
