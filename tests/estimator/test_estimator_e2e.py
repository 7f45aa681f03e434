"""Issue 4's must-show, against the real sim, sensors and estimator processes (estimator_flight.py).

A scripted flight through map2_obstacles (take-off to 0.8 m, ~0.8 m/s, along the south corridor and through
the ring's doorway: NLOS on most anchors on both sides of the ring's wall), lockstep at rtf = max, with the
sensors' default NLOS model (bias U(0.2, 0.5) m, sigma 0.3 m) and sigma_uwb = 0.1 m in line of sight. Each
flight is one stack run (~50 s of sim time, 60-100 s of wall time on the shared 2-core machine), shared by the
tests that read it.

The 2 s UWB dropout: the sensors have no outage window (only a per-range loss probability), so the dropout
is replayed offline: the run's recorded sensor messages are fed to the estimator core again, in the order
the service handles them, with the UWB epochs of 2 s left out. That the replay is the service's computation
is checked first (same poses to 1e-9).
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from estimator_flight import horizontal_rmse, nees, replay, run_flight, truth_at, yaw_rmse
from scipy.stats import chi2

from quadscout.common.geometry import wrap_angle
from quadscout.services.estimator.params import EstimatorParams

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

RMSE_LIMIT = {"ranges": 0.10, "trilateration": 0.15}
NEES_EVERY = 4.0  # s between NEES samples (the errors are correlated over seconds)


@cache
def _flight(mode: str, slam: bool = False):
    lg = run_flight(mode, nlos=True, slam=slam, record_sensors=(mode == "ranges" and not slam),
                    wall_timeout=115.0)
    assert lg.finished, f"the flight did not end in time ({lg.wall_s:.0f} s wall, {lg.sim_s:.1f} s sim):\n" + \
        lg.output[-3000:]
    return lg


def _nees_bounds(n: int, dof: int, prob: float = 0.95) -> tuple[float, float]:
    a = (1.0 - prob) / 2.0
    return chi2.ppf(a, n * dof) / n, chi2.ppf(1.0 - a, n * dof) / n


def _check_service_health(lg) -> None:
    hb = lg.heartbeat
    assert hb, "no heartbeat from the estimator"
    assert hb.get("handler_errors", 0) == 0
    # state/pose at 50 Hz (estimator.pose_rate) from 200 Hz IMU samples: one pose per four samples after the
    # start (the heartbeat is a snapshot taken while the stack still runs: the counters may be a sample apart)
    used = hb["imu"] - hb["imu_before_init"]
    assert hb["imu"] > 0 and abs(used / 4 - hb["pose_published"]) <= 1.5
    assert hb["imu_out_of_order"] == 0 and hb["imu_gap"] == 0  # lockstep: every sample, in order


@pytest.mark.parametrize("mode", ["ranges", "trilateration"])
def test_horizontal_rmse_through_nlos(mode):
    lg = _flight(mode)
    _check_service_health(lg)
    hb = lg.heartbeat
    # the path does pass NLOS spots: the filter set many ranges aside
    assert hb["uwb_range_nlos"] > 0.2 * hb["uwb_epochs"]
    rmse = horizontal_rmse(lg)
    print(f"{mode}: horizontal RMSE {rmse:.3f} m over {lg.sim_s:.0f} s ({lg.wall_s:.0f} s wall)")
    assert rmse <= RMSE_LIMIT[mode]
    # the pose stream at estimator.pose_rate, 50 Hz: one per four 200 Hz truth samples after the start, 20 ms apart
    assert len(lg.pose_t) >= 0.95 * len(lg.truth_t) / 4
    assert np.allclose(np.diff(lg.pose_t[1:]), 0.02)


@pytest.mark.parametrize("mode", ["ranges", "trilateration"])
def test_nees_within_95_percent_bounds(mode):
    lg = _flight(mode)
    e = nees(lg, every=NEES_EVERY)
    lo, hi = _nees_bounds(len(e), 7)
    print(f"{mode}: mean NEES {e.mean():.2f} over {len(e)} samples, 95 % bounds [{lo:.2f}, {hi:.2f}]")
    assert lo <= e.mean() <= hi


def test_yaw_rmse_with_slam_pose():
    lg = _flight("ranges", slam=True)
    _check_service_health(lg)
    # 40 Hz, nearly all used, up to the stamp the heartbeat was taken at (not the end of the log: the sim runs
    # on, at rtf max, for the second the harness waits for that heartbeat)
    t_hb = lg.heartbeat_stamp
    assert math.isfinite(t_hb) and t_hb <= lg.sim_s
    assert lg.heartbeat["slam_used"] > 0.9 * 40 * (t_hb - 2.0)
    assert lg.heartbeat["slam_too_old"] == 0  # handled at stamp + lockstep_delay: latency well inside
    y = math.degrees(yaw_rmse(lg))
    e = nees(lg, every=NEES_EVERY)
    lo, hi = _nees_bounds(len(e), 7)
    print(f"with slam/pose: yaw RMSE {y:.2f} deg, horizontal {horizontal_rmse(lg):.3f} m, mean NEES {e.mean():.2f} "
          f"[{lo:.2f}, {hi:.2f}]")
    assert y <= 2.0
    assert lo <= e.mean() <= hi


def test_replay_reproduces_the_service():
    lg = _flight("ranges")
    t, p, _, _, _, _ = replay(lg, EstimatorParams(uwb_mode="ranges"))
    common, i, j = np.intersect1d(np.round(t, 6), np.round(lg.pose_t, 6), return_indices=True)
    assert len(common) >= 0.99 * len(lg.pose_t)
    assert np.max(np.abs(p[i] - lg.pose_p[j])) < 1e-9


def test_two_second_uwb_dropout():
    """No UWB for 2 s while flying (on the recorded messages): error < 0.5 m, normal again within 1 s."""
    lg = _flight("ranges")
    params = EstimatorParams(uwb_mode="ranges")
    t_ref, p_ref, _, _, _, _ = replay(lg, params)
    tp_ref, _ = truth_at(lg, t_ref)
    err_ref = np.linalg.norm(p_ref[:, :2] - tp_ref[:, :2], axis=1)
    # dropouts in flight, in open corridor and at the doorway: starting every 8 s from t = 6 s
    starts = np.arange(6.0, min(lg.sim_s, lg.t_end) - 5.0, 8.0)
    assert len(starts) >= 4
    for t0 in starts:
        t1 = t0 + 2.0
        t, p, _, _, c, est = replay(lg, params, uwb_gap=(t0, t1))
        tp, _ = truth_at(lg, t)
        err = np.linalg.norm(p[:, :2] - tp[:, :2], axis=1)
        sd = np.sqrt(c[:, 0, 0] + c[:, 1, 1])
        during = (t >= t0) & (t < t1)
        after = (t >= t1 + 1.0) & (t < t1 + 3.0)
        ref_after = (t_ref >= t1 + 1.0) & (t_ref < t1 + 3.0)
        k0 = np.searchsorted(t, t0)
        print(f"dropout {t0:.0f}-{t1:.0f} s: max error {err[during].max():.3f} m (sd {sd[k0]:.3f} -> "
              f"{sd[np.searchsorted(t, t1) - 1]:.3f}), 1-3 s after {err[after].max():.3f} m (no dropout "
              f"{err_ref[ref_after].max():.3f})")
        assert err[during].max() < 0.5
        assert sd[np.searchsorted(t, t1) - 1] > sd[k0]  # the covariance grew without UWB
        # recovered: from 1 s after the dropout, about as good as the run without it (+5 cm) and as sure
        assert err[after].max() <= err_ref[ref_after].max() + 0.05
        assert sd[np.searchsorted(t, t1 + 1.0)] < 1.5 * sd[k0]
        assert est.counters["uwb_resets"] == 0


def test_yaw_error_without_slam_pose_is_honest():
    """Without slam/pose yaw is only weakly observable (the gyro bias at switch-on is ~0.5 deg/s): its error is
    larger, but inside what the filter claims."""
    lg = _flight("ranges")
    ti, pi = lg.matched(2.0)
    e = wrap_angle(lg.pose_yaw[pi] - lg.truth_yaw[ti])
    sd = np.sqrt(lg.pose_cov[pi, 6, 6])
    assert np.mean(np.abs(e) < 3 * sd) > 0.95
