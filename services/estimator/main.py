"""The estimator service: sensor/imu, sensor/uwb, sensor/sonar, sensor/uwb_anchors and slam/pose in;
state/pose (at `pose_rate`, 50 Hz) and state/uwb_fix out (docs/estimator.md, "Service").

A thin wrapper of `quadscout.services.estimator.ekf.Estimator`: every message goes to the matching `on_*` method in
stamp order (the runtime's lockstep guarantees it; slam/pose is a feedback edge, handled at its stamp +
`stack.lockstep_delay`, which the filter's latency compensation absorbs). The filter predicts with every
accepted IMU sample; the state is published with the first one at or after each multiple of 1/pose_rate s.
After each UWB epoch a new trilateration fix, if any, is published for debugging.
The filter's counters (rejections by kind) are copied into the heartbeat's counters.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.node import Node, run_service
from quadscout.services.estimator import nlos, trilateration
from quadscout.services.estimator.ekf import COUNTER_NAMES, STATE_NAMES, Estimator
from quadscout.services.estimator.params import EstimatorParams

log = logging.getLogger("quadscout.estimator")

# counters of the service itself (the filter's are COUNTER_NAMES)
SERVICE_COUNTERS = ("pose_published", "fix_published", "anchors_received", "anchors_bad", "uwb_no_anchors")


class EstimatorService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: EstimatorParams = node.cfg.service("estimator")
        self.core = Estimator(self.params, node.cfg.vehicle.sonar_mount, node.cfg.vehicle.uwb_mount,
                              node.cfg.vehicle.rest_height)
        self._fix_stamp: float | None = None
        self._initialized_logged = False
        self._state_names = list(STATE_NAMES)
        self._pose_slot = -math.inf  # the last 1/pose_rate slot a state/pose was published in
        for name in (*COUNTER_NAMES, *SERVICE_COUNTERS):
            node.counters[name] = 0
        t0 = time.perf_counter()
        trilateration.warm_up()  # numba: compile (or load the cache) before the service says it is alive
        nlos.warm_up()
        log.info("estimator: mode %s, trilateration and NLOS kernels ready (%.2f s)", self.params.uwb_mode,
                 time.perf_counter() - t0)

    def _sync_counters(self) -> None:
        self.node.counters.update(self.core.counters)

    # --- inputs --------------------------------------------------------------------------------------
    def on_anchors(self, msg: M.UwbAnchors) -> None:
        try:
            self.core.set_anchors(msg.anchor_ids.tolist(), msg.positions)
        except ValueError as e:
            self.node.counters["anchors_bad"] += 1
            log.warning("estimator: anchor table rejected: %s", e)
            return
        self.node.counters["anchors_received"] += 1
        log.info("estimator: %d UWB anchors", len(msg.anchor_ids))

    def on_imu(self, msg: M.Imu) -> None:
        core = self.core
        ok = core.on_imu(msg.header.stamp, msg.specific_force, msg.angular_rate, msg.roll, msg.pitch, msg.yaw)
        self._sync_counters()
        if not ok:
            return
        s = core.state()
        if s is None or not self._pose_due(s.stamp):
            return
        node = self.node
        node.publish(K.STATE_POSE, M.PoseEstimate(
            node.header("world", stamp=s.stamp), s.position, s.velocity, float(s.roll), float(s.pitch),
            float(s.yaw), s.covariance, self._state_names))
        node.counters["pose_published"] += 1

    def _pose_due(self, stamp: float) -> bool:
        """Whether a state/pose stamped `stamp` (s) starts a new 1/pose_rate slot (then it is taken)."""
        rate = self.params.pose_rate
        if rate <= 0:
            return True
        # 1e-6 of a slot absorbs the float error of stamps like 0.04 = 0.039999999999999994
        slot = math.floor(stamp * rate + 1e-6)
        if slot <= self._pose_slot:
            return False
        self._pose_slot = slot
        return True

    def on_uwb(self, msg: M.UwbRanges) -> None:
        core = self.core
        if core.n_anchors == 0:  # nothing to range against yet: the latched table has not arrived
            self.node.counters["uwb_no_anchors"] += 1
            return
        core.on_uwb(msg.header.stamp, msg.anchor_ids.tolist(), msg.ranges)
        self._sync_counters()
        if core.initialized and not self._initialized_logged:
            self._initialized_logged = True
            p = core.state().position if core.state() is not None else np.full(3, math.nan)
            log.info("estimator: started at t=%.3f from a UWB fix at (%.2f, %.2f, %.2f)", msg.header.stamp, *p)
        self._publish_fix()

    def on_sonar(self, msg: M.Range) -> None:
        # the sensor reads its own limits when it has no valid echo (too close / nothing in range)
        self.core.on_sonar_reading(msg.header.stamp, msg.range, msg.min_range, msg.max_range)
        self._sync_counters()

    def on_slam_pose(self, msg: M.SlamPose) -> None:
        self.core.on_slam_pose(msg.header.stamp, msg.x, msg.y, msg.yaw, msg.covariance, msg.correction)
        self._sync_counters()

    # --- outputs -------------------------------------------------------------------------------------
    def _publish_fix(self) -> None:
        got = self.core.last_fix()
        if got is None:
            return
        stamp, fix = got
        if stamp == self._fix_stamp or not fix.ok:
            return
        self._fix_stamp = stamp
        cov = np.zeros((3, 3))
        n = fix.dim
        cov[:n, :n] = fix.cov
        if n == 2:  # z was not solved: it is the filter's altitude, with the filter's variance
            s = self.core.state()
            cov[2, 2] = float(s.covariance[2, 2]) if s is not None else self.params.init_z_sigma ** 2
        node = self.node
        node.publish(K.STATE_UWB_FIX, M.UwbFix(node.header("world", stamp=stamp), np.asarray(fix.position, float),
                                               cov, int(np.count_nonzero(fix.used)), float(fix.residual)))
        node.counters["fix_published"] += 1


def setup(node: Node) -> EstimatorService:
    svc = EstimatorService(node)
    node.subscribe(K.SENSOR_UWB_ANCHORS, svc.on_anchors, latched=True)
    # fifo: the filter integrates every IMU sample; the others are cheap and each one counts
    node.subscribe(K.SENSOR_IMU, svc.on_imu)
    node.subscribe(K.SENSOR_UWB, svc.on_uwb)
    node.subscribe(K.SENSOR_SONAR, svc.on_sonar)
    node.subscribe(K.SLAM_POSE, svc.on_slam_pose)
    return svc


def main(argv: list[str] | None = None) -> int:
    return run_service("estimator", setup, argv)
