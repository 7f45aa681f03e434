"""Localisation error against interpolated truth."""

import math

import numpy as np
import pytest

from quadscout.services.metrics.localisation import interpolate_truth, pose_error


def truth_line():
    t = np.arange(0, 10.001, 0.1)  # 10 Hz
    xy = np.column_stack([t, 2 * t])  # x = t, y = 2t
    return t, xy, np.zeros_like(t)


def test_errors_use_interpolated_truth_not_the_nearest_sample():
    t, xy, yaw = truth_line()
    et = np.array([0.55, 3.25])  # between truth samples
    exy = np.column_stack([et + 0.1, 2 * et])  # 0.1 m east of truth
    e = pose_error(t, xy, yaw, et, exy, np.zeros(2))
    assert e["n"] == 2
    assert e["position_rmse_m"] == pytest.approx(0.1, abs=1e-9)  # nearest-sample truth would give ~0.11-0.15
    assert e["position_max_m"] == pytest.approx(0.1, abs=1e-9)


def test_rmse_and_max_of_known_errors():
    t, xy, yaw = truth_line()
    et = np.array([1.0, 2.0])
    exy = np.column_stack([et, 2 * et]) + np.array([[0.1, 0.0], [0.0, 0.2]])
    eyaw = np.array([0.1, -0.3])
    e = pose_error(t, xy, yaw, et, exy, eyaw)
    assert e["position_rmse_m"] == pytest.approx(math.sqrt((0.01 + 0.04) / 2))
    assert e["position_max_m"] == pytest.approx(0.2)
    assert e["yaw_rmse_rad"] == pytest.approx(math.sqrt((0.01 + 0.09) / 2))
    assert e["yaw_max_rad"] == pytest.approx(0.3)


def test_altitude_rmse_and_max_against_interpolated_truth():
    """The altitude error (issue 23): truth z interpolated at the estimate's stamps; RMSE, largest |error| and
    when it was; estimates with no altitude (NaN) and outside the truth are left out."""
    t, xy, yaw = truth_line()
    tz = 0.6 + 0.1 * t  # climbing 0.1 m/s
    et = np.array([1.05, 2.0, 3.0, 4.0, 20.0])
    ez = 0.6 + 0.1 * et + np.array([0.03, -0.04, 0.0, np.nan, 0.5])
    e = pose_error(t, xy, yaw, et, np.column_stack([et, 2 * et]), np.zeros(5), 0.1, tz, ez)
    assert e["altitude_rmse_m"] == pytest.approx(math.sqrt((0.03**2 + 0.04**2) / 3))
    assert e["altitude_max_m"] == pytest.approx(0.04) and e["altitude_max_stamp"] == pytest.approx(2.0)
    # without the altitudes there are no altitude fields
    assert "altitude_rmse_m" not in pose_error(t, xy, yaw, et, np.column_stack([et, 2 * et]), np.zeros(5))


def test_yaw_interpolates_across_pi():
    t = np.array([0.0, 1.0])
    yaw = np.array([math.pi - 0.1, -math.pi + 0.1])  # a 0.2 rad turn through ±π
    _, yi, valid = interpolate_truth(t, np.zeros((2, 2)), yaw, np.array([0.5]), max_gap=2.0)
    assert valid[0]
    assert abs(abs(yi[0]) - math.pi) < 1e-9
    e = pose_error(
        t, np.zeros((2, 2)), yaw, np.array([0.5]), np.zeros((1, 2)), np.array([math.pi]), max_gap=2.0
    )
    assert e["yaw_max_rad"] == pytest.approx(0.0, abs=1e-9)


def test_estimates_outside_or_in_truth_gaps_are_not_compared():
    t = np.array([0.0, 0.1, 0.2, 5.0, 5.1])
    xy = np.zeros((5, 2))
    est_t = np.array([-1.0, 0.15, 2.0, 5.05, 9.0])  # before, ok, in a 4.8 s gap, ok, after
    _, _, valid = interpolate_truth(t, xy, np.zeros(5), est_t, max_gap=0.1 + 1e-9)
    assert valid.tolist() == [False, True, False, True, False]
    assert pose_error(t, xy, np.zeros(5), np.array([2.0]), np.zeros((1, 2)), np.zeros(1))["n"] == 0
