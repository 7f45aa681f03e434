"""The sensors service as a real process: the test is the sim (Truth + progress), counts what comes out."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import load_config
from quadscout.common.geometry import rpy_to_quat
from quadscout.common.node import Node
from quadscout.common.world import load_world
from quadscout.services.sensors.suite import check_truth

from ..conftest import drive_sim, router_at, stack_config, start_service, stop_process

pytestmark = pytest.mark.integration

DT = 0.005  # the sim's 200 Hz truth
SENSOR_TOPICS = (K.SENSOR_IMU, K.SENSOR_SCAN, K.SENSOR_SONAR, K.SENSOR_UWB)


@pytest.fixture
def stack(tmp_path: Path):
    cfg_path, ep = stack_config(
        tmp_path, "[stack]\nservices = ['sim', 'sensors']\nmap = 'map1'\nseed = 3\nlockstep = true\n")
    cfg = load_config(cfg_path)
    with router_at(ep):
        proc = start_service("sensors", cfg_path, tmp_path / "sensors.log")
        yield cfg, proc, tmp_path
        stop_process(proc)


class Listener:
    """A plain Zenoh subscriber (no lockstep) that decodes and keeps every sensor message and heartbeat."""

    def __init__(self, cfg) -> None:
        self.keys = K.Keys(cfg.stack.vehicle)
        self.session = zenoh.open(zenoh_config(cfg.zenoh, mode="client"))
        self.msgs: dict[str, list] = defaultdict(list)
        self.beats: list[M.Heartbeat] = []
        self.lock = threading.Lock()
        self.subs = [self.session.declare_subscriber(self.keys.data(t), self._cb(t)) for t in SENSOR_TOPICS]
        self.subs.append(self.session.declare_subscriber(self.keys.heartbeat("sensors"), self._on_beat))

    def _cb(self, topic: str):
        def on_sample(s: zenoh.Sample) -> None:
            msg = M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding))
            with self.lock:
                self.msgs[topic].extend(M.each_sample(msg))  # sensor/imu comes in batches
        return on_sample

    def _on_beat(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.beats.append(M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding), M.Heartbeat))

    def counts(self) -> dict[str, int]:
        with self.lock:
            return {t: len(self.msgs[t]) for t in SENSOR_TOPICS}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def truth_at(node: Node, t: float, start) -> M.Truth:
    """Hover 1 m over start pose 0 while yawing slowly: a valid, deterministic truth stream."""
    yaw = start.yaw + 0.2 * t
    q = rpy_to_quat(0.0, 0.0, yaw)
    return M.Truth(node.header(stamp=t), np.array([start.x, start.y, 1.0]), np.asarray(q, float),
                   np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 0.2]), True)


def run_sim(sim: Node, until: float, start, deadline: float = 60.0, bad_at: float | None = None) -> None:
    """Publish truth every DT up to `until`, never further ahead of sensors than the lockstep allows."""
    def publish(t: float) -> None:
        sim.now = t
        sim.publish(K.SIM_TRUTH, truth_at(sim, t, start))
        if bad_at is not None and abs(t - bad_at) < 1e-9:
            bad = truth_at(sim, t + DT / 2, start)
            bad.orientation = bad.orientation * 1.1  # finite but not a rotation: the codec lets it through
            sim.publish(K.SIM_TRUTH, bad)
        sim.report_progress(t)

    drive_sim(sim, until, DT, publish, deadline)


def wait_for(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_sensors_publish_every_sensor_at_its_rate_in_lockstep(stack) -> None:
    cfg, proc, tmp = stack
    world = load_world("map1")
    start = world.starts[0]
    listener = Listener(cfg)
    sim = Node("sim", cfg)
    sim.track("sensors", wait_when_dead=True)
    sim.start()
    try:
        assert sim.wait_alive(["sensors"], 90.0) == [], (tmp / "sensors.log").read_text()
        time.sleep(0.3)  # the listener's subscriptions reach the router
        run_sim(sim, 2.0, start, bad_at=1.0)
        # every output of stamp ≤ 2.0 is out once sensors' progress passes 2.0 − the sim's lag
        expected = {K.SENSOR_IMU: 401, K.SENSOR_SCAN: 81, K.SENSOR_SONAR: 41, K.SENSOR_UWB: 21}
        wait_for(lambda: listener.counts() == expected, 10.0, f"{expected}, have {listener.counts()}")
        wait_for(lambda: any(b.counters.get("imu") == 401 for b in listener.beats), 5.0, "a heartbeat")
    finally:
        sim.close()
    assert proc.poll() is None, "sensors died"
    msgs = listener.msgs
    listener.close()

    # per sim second: exactly the configured rates, on the drift-free grid n / rate
    for topic, rate in ((K.SENSOR_IMU, 200), (K.SENSOR_SCAN, 40), (K.SENSOR_SONAR, 20), (K.SENSOR_UWB, 10)):
        stamps = np.array([m.header.stamp for m in msgs[topic]])
        assert np.all(np.diff(stamps) > 0), topic
        for sec in (0, 1):
            assert np.count_nonzero((stamps >= sec) & (stamps < sec + 1 - 1e-9)) == rate, (topic, sec)
        np.testing.assert_allclose(stamps * rate, np.round(stamps * rate), atol=1e-6)

    scan = msgs[K.SENSOR_SCAN][0]
    assert scan.header.frame == "laser" and len(scan.ranges) == 1081
    assert scan.range_max == 30.0 and np.all(scan.ranges <= scan.range_max)
    valid = scan.ranges[scan.ranges > scan.range_min]
    # 1 m over the floor inside map1's first room: walls within a few metres, never further than the room
    assert len(valid) > 1000 and 0.5 < np.median(valid) < 15.0
    sonar = [m.range for m in msgs[K.SENSOR_SONAR]]
    assert np.median(sonar) == pytest.approx(1.0 + (-0.05), abs=0.05)  # mount 0.05 m under the body
    imu = np.array([m.specific_force for m in msgs[K.SENSOR_IMU]])
    assert np.mean(imu[:, 2]) == pytest.approx(9.80665, abs=0.5)  # at rest: +g up (plus a turn-on bias)
    gyro = np.array([m.angular_rate for m in msgs[K.SENSOR_IMU]])
    assert np.mean(gyro[:, 2]) == pytest.approx(0.2, abs=0.05)
    uwb = msgs[K.SENSOR_UWB][0]
    assert len(uwb.anchor_ids) >= 1 and set(uwb.anchor_ids) <= {a.id for a in world.anchors}

    beat = next(b for b in listener.beats if b.counters.get("imu") == 401)
    assert beat.counters["scans"] == 81 and beat.counters["sonar"] == 41 and beat.counters["uwb"] == 21
    assert beat.counters["bad_truth"] == 1  # the non-unit quaternion was counted and dropped
    assert 0.0 < beat.counters["scan_ms"] < 100.0


def test_sensors_late_joiner_gets_the_latched_anchors(stack) -> None:
    cfg, proc, tmp = stack
    world = load_world("map1")
    # an estimator that joins after the anchors went out, free-running so that nothing waits on sim time
    late_cfg = load_config(cfg.source, ["stack.lockstep=false"])
    probe = Node("estimator", late_cfg)
    got: list[M.UwbAnchors] = []
    try:
        assert probe.wait_alive(["sensors"], 90.0) == [], (tmp / "sensors.log").read_text()
        time.sleep(0.5)
        probe.subscribe(K.SENSOR_UWB_ANCHORS, got.append, latched=True)
        end = time.monotonic() + 10.0
        while not got and time.monotonic() < end:
            probe.spin_once(0.05)
    finally:
        probe.close()
    assert len(got) == 1, "the latched anchors did not reach the late joiner"
    msg = got[0]
    assert msg.anchor_ids.tolist() == [a.id for a in world.anchors]
    np.testing.assert_allclose(msg.positions, world.anchor_positions())
    assert proc.poll() is None
    os.kill(proc.pid, signal.SIGTERM)  # a clean stop on SIGTERM
    assert proc.wait(10.0) == 0


def test_check_truth_refuses_what_is_not_a_pose() -> None:
    check_truth(np.zeros(3), np.asarray(rpy_to_quat(0.1, -0.2, 2.0)))
    check_truth(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0005]))  # within the tolerance
    for pos, q in ((np.zeros(3), np.array([0.0, 0.0, 0.0, 1.01])), (np.zeros(3), np.zeros(4)),
                   (np.zeros(2), np.array([0.0, 0.0, 0.0, 1.0])), (np.array([np.inf, 0, 0]), np.array([0, 0, 0, 1.0]))):
        with pytest.raises(ValueError):
            check_truth(pos, q)
