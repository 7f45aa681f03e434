"""Localisation error (ours): an estimated pose stream against ground truth, matched by stamp.

Truth is interpolated linearly at each estimate's stamp (position per axis; yaw unwrapped first, so
interpolation across ±π is right). An estimate is compared only when truth samples bracket its stamp no more
than `max_gap` seconds apart, so gaps in truth never turn into invented truth. Errors:
horizontal (x, y) in metres, yaw in radians, wrapped to [−π, π), and, for a stream with an altitude, the
altitude (z) in metres.
"""

from __future__ import annotations

import numpy as np

from quadscout.common.geometry import wrap_angle


def interpolate_truth(
    truth_t: np.ndarray, truth_xy: np.ndarray, truth_yaw: np.ndarray, t: np.ndarray, max_gap: float = 0.1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truth (xy (M, 2), yaw (M,)) at stamps t (M,), and a mask of the stamps where it is valid."""
    tt = np.asarray(truth_t, dtype=float)
    t = np.asarray(t, dtype=float)
    xy = np.asarray(truth_xy, dtype=float).reshape(-1, 2)
    if len(tt) == 0:
        return np.zeros((len(t), 2)), np.zeros(len(t)), np.zeros(len(t), bool)
    if np.any(np.diff(tt) < 0):
        raise ValueError("truth stamps must be non-decreasing")
    yaw_u = np.unwrap(np.asarray(truth_yaw, dtype=float))
    x = np.interp(t, tt, xy[:, 0])
    y = np.interp(t, tt, xy[:, 1])
    yaw = wrap_angle(np.interp(t, tt, yaw_u))
    # bracketing samples: right = first truth stamp >= t, left = last truth stamp <= t
    right = np.searchsorted(tt, t, side="left")
    left = np.searchsorted(tt, t, side="right") - 1
    inside = (left >= 0) & (right < len(tt))
    gap = np.full(len(t), np.inf)
    gap[inside] = tt[np.minimum(right[inside], len(tt) - 1)] - tt[np.maximum(left[inside], 0)]
    valid = inside & (gap <= max_gap * (1.0 + 1e-9) + 1e-12)  # stamps like 0.1·k are not exact in binary
    return np.column_stack([x, y]), yaw, valid


def pose_error(
    truth_t: np.ndarray,
    truth_xy: np.ndarray,
    truth_yaw: np.ndarray,
    est_t: np.ndarray,
    est_xy: np.ndarray,
    est_yaw: np.ndarray,
    max_gap: float = 0.1,
    truth_z: np.ndarray | None = None,
    est_z: np.ndarray | None = None,
) -> dict:
    """{"n", "position_rmse_m", "position_max_m", "position_mean_m", "yaw_rmse_rad", "yaw_max_rad"} of an
    estimate stream, and "altitude_rmse_m", "altitude_max_m" (the largest |z error|) and "altitude_max_stamp" (s)
    when both truth_z and est_z (m, aligned with truth_t and est_t) are given; NaN fields when nothing could be
    matched."""
    est_t = np.asarray(est_t, dtype=float)
    est_xy = np.asarray(est_xy, dtype=float).reshape(-1, 2)
    est_yaw = np.asarray(est_yaw, dtype=float)
    txy, tyaw, valid = interpolate_truth(truth_t, truth_xy, truth_yaw, est_t, max_gap)
    n = int(valid.sum())
    altitude = truth_z is not None and est_z is not None
    if n == 0:
        nan = float("nan")
        out = {
            "n": 0,
            "position_rmse_m": nan,
            "position_max_m": nan,
            "position_mean_m": nan,
            "yaw_rmse_rad": nan,
            "yaw_max_rad": nan,
        }
        if altitude:
            out.update(altitude_rmse_m=nan, altitude_max_m=nan, altitude_max_stamp=nan)
        return out
    e_pos = np.hypot(*(est_xy[valid] - txy[valid]).T)
    e_yaw = np.abs(wrap_angle(est_yaw[valid] - tyaw[valid]))
    out = {
        "n": n,
        "position_rmse_m": float(np.sqrt(np.mean(e_pos**2))),
        "position_max_m": float(e_pos.max()),
        "position_mean_m": float(e_pos.mean()),
        "yaw_rmse_rad": float(np.sqrt(np.mean(e_yaw**2))),
        "yaw_max_rad": float(e_yaw.max()),
    }
    if altitude:
        tz = np.interp(est_t, np.asarray(truth_t, float), np.asarray(truth_z, float))
        ez = np.asarray(est_z, float)
        ok = valid & np.isfinite(ez)
        e_z = np.abs(ez[ok] - tz[ok])
        nan = float("nan")
        out["altitude_rmse_m"] = float(np.sqrt(np.mean(e_z**2))) if len(e_z) else nan
        out["altitude_max_m"] = float(e_z.max()) if len(e_z) else nan
        out["altitude_max_stamp"] = float(est_t[ok][np.argmax(e_z)]) if len(e_z) else nan
    return out
