"""slam/pose's `correction` count (a map-frame jump of the mapper's pose graph): the estimator moves onto the
new frame instead of filtering the jump as motion."""

from __future__ import annotations

import numpy as np
from estimator_synthetic import ScenarioConfig, make_scenario, run

from quadscout.services.estimator.ekf import Estimator
from quadscout.services.estimator.params import EstimatorParams


def _started(seed=2, seconds=5.0):
    sc = make_scenario(ScenarioConfig(seed=seed, duration=seconds, slam=False))
    est = Estimator(EstimatorParams())
    run(est, sc)
    return sc, est


def test_a_new_correction_shifts_position_and_yaw_not_velocity():
    _, est = _started()
    s0 = est.state()
    t = s0.stamp
    cov = np.diag([0.02**2, 0.02**2, 0.01**2])
    # in the current frame: used (or gated) as a measurement, no shift
    est.on_slam_pose(t, s0.position[0], s0.position[1], s0.yaw, cov, correction=0)
    s1 = est.state()
    # the map frame jumps 0.3 m / 2 deg (a loop closed): the same pose in the new frame
    jump = np.array([0.3, -0.2, np.radians(2.0)])
    assert est.on_slam_pose(t, s1.position[0] + jump[0], s1.position[1] + jump[1], s1.yaw + jump[2], cov,
                            correction=1) is True
    s2 = est.state()
    assert est.counters["slam_corrections"] == 1 and est.counters["slam_gated"] == 0
    assert np.allclose(s2.position[:2] - s1.position[:2], jump[:2], atol=1e-9)
    assert abs(s2.yaw - s1.yaw - jump[2]) < 1e-9
    assert np.allclose(s2.velocity, s1.velocity)  # the jump is not motion
    assert np.allclose(s2.covariance, s1.covariance)
    # the next pose of the same correction is filtered as usual (consistent: used, not gated)
    assert est.on_slam_pose(t, s2.position[0], s2.position[1], s2.yaw, cov, correction=1) is True
    assert est.counters["slam_corrections"] == 1


def test_without_the_count_the_same_jump_is_gated():
    """The jump of the test above as plain motion: the gate refuses it (what the count is for)."""
    _, est = _started()
    s0 = est.state()
    cov = np.diag([0.02**2, 0.02**2, 0.01**2])
    est.on_slam_pose(s0.stamp, s0.position[0], s0.position[1], s0.yaw, cov)
    s1 = est.state()
    assert est.on_slam_pose(s0.stamp, s1.position[0] + 0.3, s1.position[1] - 0.2, s1.yaw + np.radians(2), cov) \
        is False
    assert est.counters["slam_gated"] == 1 and est.counters["slam_corrections"] == 0


def test_the_first_slam_pose_sets_the_count_without_a_shift():
    """An estimator that starts while the mapper is at correction 5 (a restart) takes it as its frame."""
    _, est = _started()
    s0 = est.state()
    cov = np.diag([0.02**2, 0.02**2, 0.01**2])
    est.on_slam_pose(s0.stamp, s0.position[0] + 1.0, s0.position[1], s0.yaw, cov, correction=5)
    assert est.counters["slam_corrections"] == 0 and est.counters["slam_gated"] == 1
