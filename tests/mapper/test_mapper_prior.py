"""The mapper's motion prior: the newest state/pose before a scan, carried forward to the scan's stamp.

state/pose comes at 50 Hz (estimator.pose_rate) and scans at 40 Hz, so a scan's newest pose is 0-15 ms older
than the scan; the prior is that pose moved on with its velocity and the yaw rate between the last two poses.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest

from quadscout.common import messages as M  # noqa: N812
from quadscout.common.config import load_config
from quadscout.services.estimator.ekf import STATE_NAMES
from quadscout.services.mapper.main import MapperService
from quadscout.services.mapper.mapper import extrapolate_pose


class FakeNode:
    def __init__(self, tmp_path) -> None:
        self.cfg = load_config(None, [f'mapper.snapshot_dir="{tmp_path}"'], check_services=False)
        self.counters: dict = defaultdict(int)
        self.now = 0.0


def _pose(t: float, x: float, y: float, yaw: float, vx: float, vy: float) -> M.PoseEstimate:
    n = len(STATE_NAMES)
    return M.PoseEstimate(M.Header(t, 0, "world"), np.array([x, y, 0.6]), np.array([vx, vy, 0.0]), 0.0, 0.0,
                          yaw, np.eye(n) * 1e-4, list(STATE_NAMES))


def test_extrapolation_is_constant_velocity_and_yaw_rate():
    x, y, z, roll, pitch, yaw = extrapolate_pose((1.0, 2.0, 0.5, 0.1, -0.1, 3.1), (1.0, -0.5, 0.2), 2.0, 0.05)
    assert (x, y, z, roll, pitch) == pytest.approx((1.05, 1.975, 0.51, 0.1, -0.1))
    assert yaw == pytest.approx(3.2 - 2 * math.pi)  # wrapped to (-pi, pi]


def test_prior_is_the_newest_pose_carried_to_the_scan(tmp_path):
    svc = MapperService(FakeNode(tmp_path))
    # flying +x at 1 m/s and turning at 0.5 rad/s: poses at 0.00, 0.02, 0.04
    for k in range(3):
        t = 0.02 * k
        svc.on_pose(_pose(t, t, 0.0, 0.5 * t, 1.0, 0.0))
    t_pose, (x, y, _, _, _, yaw) = svc.prior_at(0.055)  # 15 ms after the newest pose
    assert t_pose == pytest.approx(0.04)
    assert x == pytest.approx(0.055) and y == pytest.approx(0.0) and yaw == pytest.approx(0.0275)
    t_pose, pose = svc.prior_at(0.04)  # a scan at a pose's own stamp gets that pose unchanged
    assert t_pose == pytest.approx(0.04) and pose[0] == pytest.approx(0.04) and pose[5] == pytest.approx(0.02)
    assert svc.prior_at(-0.01) is None
    # a pose long gone is carried forward no further than max_prior_age (then it counts as stale)
    _, (x, *_) = svc.prior_at(5.0)
    assert x == pytest.approx(0.04 + svc.params.max_prior_age)
