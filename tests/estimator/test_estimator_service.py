"""The estimator service's wiring (services/estimator/main.py).

Two levels:
- the handlers with a stand-in node (no Zenoh): messages of the real types from a synthetic flight in, what is
  published and counted out;
- the real `python -m quadscout.services.estimator` process under the supervisor, fed over Zenoh by an in-process
  "sensors" node in lockstep: state/pose at IMU rate (pose_rate 0), state/uwb_fix, counters in the heartbeat, bad input.
"""

from __future__ import annotations

import io
import math
import threading
import time
from collections import defaultdict

import numpy as np
import pytest
from estimator_flight import _free_port
from estimator_synthetic import ANCHOR_IDS, ANCHORS, ScenarioConfig, make_scenario

from quadscout.common import keys as K  # noqa: N812
from quadscout.common import messages as M  # noqa: N812
from quadscout.common.config import load_config
from quadscout.common.node import Node
from quadscout.services.estimator.ekf import COUNTER_NAMES, NX, STATE_NAMES
from quadscout.services.estimator.main import SERVICE_COUNTERS, EstimatorService, setup
from quadscout.supervisor import Supervisor


class FakeNode:
    """What EstimatorService uses of common.node.Node: cfg, counters, now, header(), publish(), subscribe()."""

    def __init__(self, overrides=()) -> None:
        self.cfg = load_config(None, list(overrides), check_services=False)
        self.counters: dict = defaultdict(int)
        self.now = 0.0
        self.published: list[tuple[str, object]] = []
        self.subs: list[tuple[str, object, bool]] = []

    def header(self, frame: str = "world", stamp: float | None = None) -> M.Header:
        return M.Header(self.now if stamp is None else stamp, 0, frame)

    def publish(self, topic, msg, *, latched=False) -> None:
        M.decode(topic, *M.encode(M.as_sent(topic, msg)))  # what goes out must survive the codec (schema, finiteness)
        self.published.append((topic, msg))

    def subscribe(self, topic, handler, *, queue="fifo", latched=False) -> None:
        self.subs.append((topic, handler, latched))

    def of(self, topic: str) -> list:
        return [m for t, m in self.published if t == topic]


def _messages(seconds: float = 6.0, seed: int = 3):
    """The synthetic flight's sensor data as bus messages, in handling order: list of (topic, msg)."""
    sc = make_scenario(ScenarioConfig(seed=seed, duration=seconds, slam=False))
    out = []
    for _, _, kind, ev in sc.events:
        t = ev[0]
        if kind == "imu":
            _, f, w, roll, pitch, yaw = ev
            out.append((K.SENSOR_IMU, M.Imu(M.Header(t, 0, "body"), np.asarray(f, float), np.asarray(w, float),
                                             float(roll), float(pitch), float(yaw))))
        elif kind == "uwb":
            _, ids, r = ev
            out.append((K.SENSOR_UWB, M.UwbRanges(M.Header(t, 0, "world"), np.asarray(ids, np.int32),
                                                   np.asarray(r, float))))
        elif kind == "sonar":
            out.append((K.SENSOR_SONAR, M.Range(M.Header(t, 0, "sonar"), float(ev[1]), 0.1524, 6.45, 0.35)))
    return out


def _anchors() -> M.UwbAnchors:
    return M.UwbAnchors(M.Header(0.0, 0, "world"), np.asarray(ANCHOR_IDS, np.int32), np.asarray(ANCHORS, float))


def _feed(svc: EstimatorService, node: FakeNode, msgs) -> None:
    handlers = {K.SENSOR_IMU: svc.on_imu, K.SENSOR_UWB: svc.on_uwb, K.SENSOR_SONAR: svc.on_sonar,
                K.SLAM_POSE: svc.on_slam_pose}
    for topic, msg in msgs:
        node.now = msg.header.stamp
        handlers[topic](msg)


def test_subscriptions():
    node = FakeNode()
    setup(node)
    subs = {t: latched for t, _, latched in node.subs}
    assert subs == {K.SENSOR_UWB_ANCHORS: True, K.SENSOR_IMU: False, K.SENSOR_UWB: False,
                    K.SENSOR_SONAR: False, K.SLAM_POSE: False}


@pytest.mark.parametrize(("mode", "pose_rate"), [("ranges", 0.0), ("trilateration", 0.0), ("ranges", 50.0)])
def test_pose_rate_and_fix_per_epoch(mode, pose_rate):
    node = FakeNode([f'estimator.uwb_mode="{mode}"', f"estimator.pose_rate={pose_rate}"])
    svc = EstimatorService(node)
    svc.on_anchors(_anchors())
    msgs = _messages()
    _feed(svc, node, msgs)
    poses = node.of(K.STATE_POSE)
    imu = [m for t, m in msgs if t == K.SENSOR_IMU]
    uwb = [m for t, m in msgs if t == K.SENSOR_UWB]
    # from the first IMU sample after the first UWB epoch (the start): every sample at pose_rate 0; at 50 Hz
    # the 200 Hz samples on the 20 ms grid (after the first)
    t0 = uwb[0].header.stamp
    after = [m.header.stamp for m in imu if m.header.stamp > t0]
    if pose_rate == 0:
        expected = after
    else:
        expected = after[:1] + [t for t in after[1:] if abs(t / 0.02 - round(t / 0.02)) < 1e-6]
        assert len(expected) > 250 and np.allclose(np.diff(expected[1:]), 0.02)
    assert [p.header.stamp for p in poses] == expected
    p = poses[-1]
    assert p.state_names == list(STATE_NAMES)
    assert p.covariance.shape == (len(STATE_NAMES), len(STATE_NAMES))
    assert np.all(np.linalg.eigvalsh(p.covariance) > 0)
    assert p.roll == imu[-1].roll and p.pitch == imu[-1].pitch  # passed through from the AHRS
    fixes = node.of(K.STATE_UWB_FIX)
    assert len(fixes) >= 0.9 * len(uwb)  # every epoch with a good fix (all 6 anchors in view here)
    f = fixes[-1]
    assert f.covariance.shape == (3, 3) and f.n_ranges >= 3 and 0.0 <= f.residual < 0.5
    assert np.all(np.linalg.eigvalsh(f.covariance) > 0)
    # the counters: every name of the filter and of the service, equal to the filter's own
    for name in (*COUNTER_NAMES, *SERVICE_COUNTERS):
        assert name in node.counters
    assert node.counters["imu"] == svc.core.counters["imu"] == len(imu)
    assert node.counters["pose_published"] == len(poses)
    assert node.counters["fix_published"] == len(fixes)


def test_uwb_before_anchors_is_counted_not_used():
    node = FakeNode()
    svc = EstimatorService(node)
    msgs = _messages(2.0)
    _feed(svc, node, msgs)
    assert not node.of(K.STATE_POSE)
    assert node.counters["uwb_no_anchors"] == sum(t == K.SENSOR_UWB for t, _ in msgs)
    svc.on_anchors(_anchors())  # the latched table arrives late: from now on it starts
    _feed(svc, node, _messages(4.0)[len(msgs):])
    assert node.of(K.STATE_POSE)


def test_sonar_at_its_limits_is_not_an_altitude():
    node = FakeNode()
    svc = EstimatorService(node)
    svc.on_sonar(M.Range(M.Header(0.0, 0, "sonar"), 0.1524, 0.1524, 6.45, 0.35))  # too close: reads min
    svc.on_sonar(M.Range(M.Header(0.05, 0, "sonar"), 6.45, 0.1524, 6.45, 0.35))  # no echo: reads max
    assert node.counters["sonar_out_of_span"] == 2
    assert node.counters["sonar_before_init"] == 0


def test_bad_input_is_counted_never_raised():
    node = FakeNode()
    svc = EstimatorService(node)
    svc.on_anchors(_anchors())
    msgs = _messages(4.0)
    _feed(svc, node, msgs)
    n_pose = len(node.of(K.STATE_POSE))
    last = msgs[-1][1].header.stamp
    bad = [
        M.UwbRanges(M.Header(last, 0, "world"), np.array([99, 10], np.int32), np.array([3.0, 2.0])),  # unknown
        M.UwbRanges(M.Header(last, 0, "world"), np.array([10, 11], np.int32), np.array([-1.0, 0.0])),  # <= 0
        M.UwbRanges(M.Header(last, 0, "world"), np.array([10, 10], np.int32), np.array([2.0, 2.0])),  # dup
    ]
    for m in bad:
        svc.on_uwb(m)
    old_imu = next(m for t, m in msgs if t == K.SENSOR_IMU)  # out of order
    svc.on_imu(old_imu)
    svc.on_slam_pose(M.SlamPose(M.Header(last, 0, "world"), 1.0, 2.0, 0.0, -np.eye(3), 1.0))  # not pos. def.
    svc.on_anchors(M.UwbAnchors(M.Header(last, 0, "world"), np.array([1, 1], np.int32), np.zeros((2, 3))))
    c = node.counters
    assert c["uwb_unknown_anchor"] == 2 and c["uwb_bad_range"] == 2
    assert c["imu_out_of_order"] == 1 and c["slam_bad"] == 1 and c["anchors_bad"] == 1
    assert len(node.of(K.STATE_POSE)) == n_pose  # nothing published for a rejected IMU sample
    assert svc.core.n_anchors == len(ANCHOR_IDS)  # the bad table did not replace the good one


# --------------------------------------------------------------------------- the real process, over Zenoh
def test_service_process_over_the_bus(tmp_path):
    """`python -m quadscout.services.estimator` under the supervisor, fed by an in-process "sensors" node (lockstep)."""
    port = _free_port()
    cfg_path = tmp_path / "stack.toml"
    cfg_path.write_text("\n".join([
        "[stack]", f'vehicle = "svc{port}"', 'services = ["sensors", "estimator"]', 'required = ["estimator"]',
        "lockstep = true", "[estimator]", "pose_rate = 0.0", "[zenoh]", f'connect = ["tcp/127.0.0.1:{port}"]',
        f'router_listen = ["tcp/127.0.0.1:{port}"]', "[supervisor]", "start_timeout = 60.0", "restart_limit = 0",
        "grace_period = 2.0", ""]))
    cfg = load_config(cfg_path)
    out = io.StringIO()
    sup = Supervisor(cfg, config_path=str(cfg_path), out=out, color=False)
    sup.children.pop("sensors")  # played by this test
    msgs = _messages(5.0)
    n_imu_after_start = sum(1 for t, m in msgs if t == K.SENSOR_IMU
                            and m.header.stamp > next(m for t, m in msgs if t == K.SENSOR_UWB).header.stamp)
    got: dict[str, list] = defaultdict(list)
    hb: dict = {}
    sup.start()  # the router lives in the supervisor: start it (and the estimator) first, then join
    sensors = col = None
    try:
        sensors = Node("sensors", sup.config_for("sensors"))
        col = Node("collector", sup.config_for("reader"))  # only listens
        for topic in (K.STATE_POSE, K.STATE_UWB_FIX):
            col.subscribe(topic, got[topic].append)
        ev = threading.Event()

        def on_hb(sample) -> None:
            msg = M.decode(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))
            hb.clear()
            hb.update(msg.counters)
            ev.set()

        hb_sub = col.bus.session.declare_subscriber(K.Keys(cfg.stack.vehicle).heartbeat("estimator"), on_hb)
        col.start()
        sensors.start()
        sensors.publish(K.SENSOR_UWB_ANCHORS, _anchors(), latched=True)
        sensors.report_progress(0.0)
        time.sleep(0.5)
        bad_sent = 0
        for k, (topic, msg) in enumerate(msgs):
            sensors.publish(topic, msg)
            if topic == K.SENSOR_UWB and k > len(msgs) // 2 and bad_sent < 3:  # bad epochs mid-flight
                sensors.publish(K.SENSOR_UWB, M.UwbRanges(msg.header, np.array([77], np.int32), np.array([1.0])))
                bad_sent += 1
            sensors.report_progress(msg.header.stamp)
            if k % 20 == 0:
                # Let the estimator keep up (no wall-time pacing otherwise), and let this process's Zenoh thread
                # run: the router and the collector live here too, and their callbacks need the GIL this loop
                # holds. Paced every 50 messages, a fresh-clone CI run on a loaded machine once lost the
                # collector's link mid-run ("estimator is gone", 832 of 999 poses).
                time.sleep(0.005)
        sensors.report_progress(msgs[-1][1].header.stamp + 1.0)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and len(got[K.STATE_POSE]) < n_imu_after_start:
            col.spin_once(0.05)
        ev.clear()
        t_hb = time.monotonic() + 5.0
        while time.monotonic() < t_hb and not (ev.is_set() and hb.get("imu", 0) == sum(
                t == K.SENSOR_IMU for t, _ in msgs)):
            col.spin_once(0.05)
        hb_sub.undeclare()
        assert sup.is_alive("estimator")
    finally:
        for n in (sensors, col):
            if n is not None:
                n.close()
        sup.stop()
    poses = got[K.STATE_POSE]
    assert len(poses) == n_imu_after_start, out.getvalue()[-2000:]
    stamps = [p.header.stamp for p in poses]
    assert stamps == sorted(stamps)
    assert poses[-1].state_names == list(STATE_NAMES) and poses[-1].covariance.shape == (NX, NX)
    assert len(got[K.STATE_UWB_FIX]) > 0.9 * sum(t == K.SENSOR_UWB for t, _ in msgs)
    assert hb["uwb_unknown_anchor"] == 3 and hb.get("handler_errors", 0) == 0
    assert hb["pose_published"] == len(poses)
    assert math.isfinite(poses[-1].position[0])
