"""Entropy of the trajectory, thesis §4.2.2.4, exactly as the thesis computed it, and Shannon's.

The thesis took MATLAB's hist3() of the trajectory and then entropy() of that histogram as an image:

    E = entropy(hist3(xy))

entropy(I) (Image Processing Toolbox) does: I = im2uint8(I) for a non-logical I; p = imhist(I) (256 bins);
p(p == 0) = []; p = p / numel(I); E = −Σ p·log2(p). im2uint8 on a double image scales [0, 1] to [0, 255] and
saturates: a bin count of 0 becomes 0 and every count ≥ 1 becomes 255. So the image has two grey levels and

    H_thesis = −f·log2(f) − (1 − f)·log2(1 − f),    f = (bins visited) / (bins in the histogram)

the binary entropy of the visited fraction: it depends only on how many bins were visited and on how many
bins the histogram has, not on how long the vehicle stayed in each. The thesis does not give hist3's bins;
hist3's default is 10×10 bins over the data's own extent. We report both: the default variant, and the one
we use (bins of a fixed size over the map's bounding box, so runs on one map are comparable).

Beside it, the Shannon entropy of the visit distribution (thesis eq. 4.2 applied to where the time went):
p_i = fraction of the flight time spent in bin i, H = −Σ p_i·log2(p_i) (bits).
"""

from __future__ import annotations

import math

import numpy as np


def im2uint8(image: np.ndarray) -> np.ndarray:
    """MATLAB im2uint8 of a double image: values in [0, 1] → round(255·v), saturating outside [0, 1]."""
    v = np.clip(np.asarray(image, dtype=float), 0.0, 1.0)
    return np.floor(v * 255.0 + 0.5).astype(np.uint8)


def matlab_entropy(image: np.ndarray) -> float:
    """MATLAB entropy(I) of a double image (bits): im2uint8, 256-bin imhist, −Σ p·log2 p over p > 0."""
    u = im2uint8(image).ravel()
    if u.size == 0:
        return 0.0
    p = np.bincount(u, minlength=256).astype(float)
    p = p[p > 0] / u.size
    return float(-np.sum(p * np.log2(p)))


def densify(xy: np.ndarray, max_step: float) -> np.ndarray:
    """The polyline with points inserted so that consecutive points are at most max_step (m) apart.

    Used so that the set of bins the trajectory crosses does not depend on the truth sample rate.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) < 2:
        return xy
    seg = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    n = np.maximum(np.ceil(seg / max_step).astype(np.int64), 1)
    out = [xy[:1]]
    # segment k contributes the points at s = j/n_k, j = 1..n_k
    idx = np.repeat(np.arange(len(seg)), n)
    j = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 1
    s = (j / np.repeat(n, n))[:, None]
    out.append(xy[idx] + s * (xy[idx + 1] - xy[idx]))
    return np.concatenate(out)


def box_edges(bounds: tuple[float, float, float, float], bin_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Bin edges of bin_size (m) from (xmin, ymin) covering (xmin, ymin, xmax, ymax); the last overhangs."""
    xmin, ymin, xmax, ymax = bounds
    nx = max(int(math.ceil((xmax - xmin) / bin_size - 1e-9)), 1)
    ny = max(int(math.ceil((ymax - ymin) / bin_size - 1e-9)), 1)
    return xmin + bin_size * np.arange(nx + 1), ymin + bin_size * np.arange(ny + 1)


def trajectory_histogram(
    xy: np.ndarray, edges: tuple[np.ndarray, np.ndarray], weights: np.ndarray | None = None
) -> np.ndarray:
    """hist3-like 2D histogram (nx, ny) of (N, 2) points over the given edges; points outside are dropped."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    h, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=edges, weights=weights)
    return h


def thesis_entropy(hist: np.ndarray) -> float:
    """The thesis's H: MATLAB entropy() of the histogram image (binary entropy of the visited fraction)."""
    return matlab_entropy(hist)


def shannon_entropy(hist: np.ndarray) -> float:
    """Plain Shannon entropy (bits) of the normalised histogram, eq. 4.2 with b = 2."""
    h = np.asarray(hist, dtype=float).ravel()
    total = h.sum()
    if total <= 0:
        return 0.0
    p = h[h > 0] / total
    return float(-np.sum(p * np.log2(p)))


def time_weights(stamps: np.ndarray) -> np.ndarray:
    """Time (s) each sample stands for: half the interval to each neighbour (the trapezoid rule)."""
    t = np.asarray(stamps, dtype=float)
    if len(t) < 2:
        return np.ones(len(t))
    dt = np.diff(t)
    w = np.zeros(len(t))
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w


def entropy_metrics(
    xy: np.ndarray,
    stamps: np.ndarray | None,
    bounds: tuple[float, float, float, float],
    bin_size: float = 0.5,
    hist3_bins: int = 10,
) -> dict:
    """Every entropy of a trajectory ((N, 2) world points, m; stamps s or None for equal weights).

    Returns {"H": thesis-exact over the map's bounding box with bin_size bins, "H_hist3_default": thesis-exact
    with MATLAB hist3's default 10×10 bins over the trajectory's extent, "H_shannon": Shannon entropy of the
    time spent per bin (same bins as H), "bins_visited", "bins_total", "bin_size_m"}.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    edges = box_edges(bounds, bin_size)
    bins_total = (len(edges[0]) - 1) * (len(edges[1]) - 1)
    if len(xy) == 0:
        return {
            "H": 0.0,
            "H_hist3_default": 0.0,
            "H_shannon": 0.0,
            "bins_visited": 0,
            "bins_total": bins_total,
            "bin_size_m": bin_size,
        }
    visits = trajectory_histogram(densify(xy, bin_size / 4.0), edges)
    w = time_weights(stamps) if stamps is not None else np.ones(len(xy))
    dwell = trajectory_histogram(xy, edges, weights=w)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    hi = np.where(hi > lo, hi, lo + 1e-9)  # a single point: one bin
    default_edges = (np.linspace(lo[0], hi[0], hist3_bins + 1), np.linspace(lo[1], hi[1], hist3_bins + 1))
    default_hist = trajectory_histogram(xy, default_edges)
    return {
        "H": thesis_entropy(visits),
        "H_hist3_default": thesis_entropy(default_hist),
        "H_shannon": shannon_entropy(dwell),
        "bins_visited": int(np.count_nonzero(visits)),
        "bins_total": int(bins_total),
        "bin_size_m": float(bin_size),
    }
