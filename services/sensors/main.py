"""The sensors service: sim/truth in, sensor/imu, sensor/scan, sensor/sonar, sensor/uwb out (docs/sensors.md).

On every truth sample it asks the SensorSuite which sensors are due at that stamp (each on its own drift-free
grid n / rate) and publishes them stamped with the truth's stamp. The anchor table is published once,
latched, at start-up, so an estimator that joins late still learns the anchors from the bus.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.node import Node, run_service
from quadscout.common.world import load_world
from quadscout.services.sensors.params import SensorsParams
from quadscout.services.sensors.suite import SensorSuite, check_truth

log = logging.getLogger("quadscout.sensors")


class SensorsService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: SensorsParams = node.cfg.service("sensors")
        self.world = load_world(node.cfg.stack.map)
        self.suite = SensorSuite(self.world, self.params, seed=node.cfg.stack.seed, vehicle=node.cfg.vehicle)
        for name in ("scans", "imu", "sonar", "uwb", "bad_truth"):
            node.counters[name] = 0
        node.counters["scan_ms"] = 0.0
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile the ray-casting kernel before the service says it is alive (no random numbers drawn)."""
        s = self.world.starts[0] if self.world.starts else None
        pos = np.array([s.x, s.y, 0.5] if s else [0.0, 0.0, 0.5])
        q = np.array([0.0, 0.0, 0.0, 1.0])
        t0 = time.perf_counter()
        self.suite.lidar.true_ranges(pos, q)
        log.info("sensors: ray caster ready (%s, %.2f s)", self.params.raycaster, time.perf_counter() - t0)

    def publish_anchors(self) -> None:
        ids, positions = self.suite.anchors()
        msg = M.UwbAnchors(self.node.header("world"), ids.astype(np.int32),
                           np.asarray(positions, float).reshape(-1, 3))
        self.node.publish(K.SENSOR_UWB_ANCHORS, msg, latched=True)
        log.info("sensors: %d UWB anchors of %s published (latched)", len(ids), self.world.name)

    def on_truth(self, msg: M.Truth) -> None:
        try:
            check_truth(msg.position, msg.orientation)
        except ValueError as e:
            self.node.counters["bad_truth"] += 1
            if self.node.counters["bad_truth"] == 1:
                log.warning("sensors: dropped a truth sample at t=%.3f (further ones only counted): %s",
                            msg.header.stamp, e)
            return
        node, suite = self.node, self.suite
        t = msg.header.stamp
        pos, q = msg.position, msg.orientation
        for sensor in suite.due(t):
            if sensor == "imu":
                s = suite.imu(t, msg.acceleration, msg.angular_rate, q)
                node.publish(K.SENSOR_IMU, M.Imu(node.header("body"), np.asarray(s.specific_force, float),
                                                 np.asarray(s.angular_rate, float), float(s.roll),
                                                 float(s.pitch), float(s.yaw)))
                node.counters["imu"] += 1
            elif sensor == "scan":
                t0 = time.perf_counter()
                sc = suite.scan(pos, q)
                node.counters["scan_ms"] = round((time.perf_counter() - t0) * 1e3, 4)
                node.publish(K.SENSOR_SCAN, M.LaserScan(
                    node.header("laser"), float(sc.angle_min), float(sc.angle_increment), float(sc.range_min),
                    float(sc.range_max), np.asarray(sc.ranges, np.float32)))
                node.counters["scans"] += 1
            elif sensor == "sonar":
                r = suite.sonar(pos, q)
                node.publish(K.SENSOR_SONAR, M.Range(node.header("sonar"), float(r.range), float(r.min_range),
                                                     float(r.max_range), float(r.field_of_view)))
                node.counters["sonar"] += 1
            elif sensor == "uwb":
                u = suite.uwb(pos, q)
                node.publish(K.SENSOR_UWB, M.UwbRanges(
                    node.header("world"), np.asarray(u.anchor_ids, np.int32), np.asarray(u.ranges, float)))
                node.counters["uwb"] += 1


def setup(node: Node) -> SensorsService:
    svc = SensorsService(node)
    svc.publish_anchors()
    # fifo, not latest: the IMU integrates every sample, and in lockstep every one is handled anyway
    node.subscribe(K.SIM_TRUTH, svc.on_truth)
    return svc


def main(argv: list[str] | None = None) -> int:
    return run_service("sensors", setup, argv)
