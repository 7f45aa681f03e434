"""The map in the anchors' frame: the translation that carries the pose graph's frame onto the UWB fixes.

The graph's own frame is the first keyframe's pose, i.e. whatever the estimator said at the first scan (an
error there stays in the map for the whole run). The UWB fixes are absolute positions in the anchors' frame,
each good to ~0.1 m in line of sight but biased by 0.2–0.5 m where a range goes through a wall, and for
seconds at a time (the same wall). So they are used for what they are good at — the map's offset, one
translation fitted to all of them — and not for its shape, which the scans give to a centimetre: a prior per
keyframe would let a stretch of biased fixes bend the map locally. The heading stays the first scan's (the
estimator's gyro-bias-corrected yaw, ~0.05°): a position fit over a few metres of flight with such biases
could only make it worse.

Fixes are first merged per square metre (`per_place`): the error of a fix is a function of where the tag is, so
the hundreds of fixes of a hover are one observation. The fit is an M-estimate (iteratively reweighted least squares from the median): t minimises
Σ ρ(|f_i − (p_i + t)|/σ_i) over fixes f_i and the graph positions p_i of the body at the fixes, ρ Tukey's
biweight with c = 4.685 (95 % efficient on Gaussian noise): a fix more than c σ off has no weight at all,
so a long stretch of wall-biased fixes cannot drag the map (a Huber kernel still would, linearly). Pure numpy.
"""

from __future__ import annotations

import numpy as np

TUKEY_C = 4.685  # in sigmas
PLACE = 1.0  # m: fixes within one such square share their error (the same walls block the same anchors)


def per_place(points: np.ndarray, fixes: np.ndarray, sigmas: np.ndarray, place: float = PLACE
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One observation per `place`-sized square of the fixes: the mean point and the median of fix − point,
    with the median sigma (not divided by the count: a UWB error is a function of where the tag is, so a hover's hundred fixes
    carry one place's bias, not a hundred independent errors)."""
    fixes = np.asarray(fixes, np.float64).reshape(-1, 2)
    points = np.asarray(points, np.float64).reshape(-1, 2)
    sigmas = np.asarray(sigmas, np.float64).reshape(-1)
    if len(fixes) == 0:
        return points, fixes, sigmas
    cells = np.floor(fixes / place).astype(np.int64)
    _, inv = np.unique(cells, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    n = inv.max() + 1
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(n + 1))
    d = fixes - points
    P = np.empty((n, 2))
    D = np.empty((n, 2))
    S = np.empty(n)
    for j in range(n):
        idx = order[bounds[j]:bounds[j + 1]]
        P[j] = points[idx].mean(axis=0)
        D[j] = np.median(d[idx], axis=0)  # the median: a blocked anchor's minority of fixes does not pull
        S[j] = np.median(sigmas[idx])
    return P, P + D, S


def fit_offset(points: np.ndarray, fixes: np.ndarray, sigmas: np.ndarray, iterations: int = 20
               ) -> tuple[np.ndarray, float]:
    """(t (2,), its standard error (m)) with fixes ≈ points + t. points, fixes: (n, 2) m; sigmas: (n,) m, the
    fixes' std. The standard error is that of a weighted mean with the final weights, as if the fixes were
    independent (they are not: a lower bound)."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    fixes = np.asarray(fixes, np.float64).reshape(-1, 2)
    s = np.maximum(np.asarray(sigmas, np.float64).reshape(-1), 1e-6)
    if len(points) == 0:
        return np.zeros(2), float("inf")
    d = fixes - points
    w0 = 1.0 / s**2
    t = np.median(d, axis=0)
    w = w0
    for _ in range(iterations):
        r = np.hypot(*(d - t).T) / s
        w = w0 * np.where(r < TUKEY_C, (1.0 - (r / TUKEY_C) ** 2) ** 2, 0.0)
        if w.sum() <= 0.0:
            break
        t_new = (w[:, None] * d).sum(axis=0) / w.sum()
        if np.hypot(*(t_new - t)) < 1e-6:
            t = t_new
            break
        t = t_new
    return t, float(np.sqrt(1.0 / w.sum())) if w.sum() > 0 else float("inf")
