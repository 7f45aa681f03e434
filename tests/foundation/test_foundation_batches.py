"""Batch topics (sim/truth, sensor/imu): samples go out in one message per progress report and are handled one
at a time at their own stamps, as if each had come alone; every kind of bad batch is a DecodeError."""

from __future__ import annotations

import math
from collections import defaultdict

import msgpack
import numpy as np
import pytest

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import Bus
from quadscout.common.events import EventQueue, Subscription
from quadscout.common.lockstep import Upstream

IMU_KEY = "quadscout/uav1/sensor/imu"


def imu(t: float, x: float = 0.0) -> M.Imu:
    return M.Imu(M.Header(t, 0, "body"), np.array([x, 0.0, 9.81]), np.array([0.0, 0.0, 0.1]), 0.01, -0.02, 1.5)


def truth(t: float) -> M.Truth:
    return M.Truth(M.Header(t), np.array([t, 1.0, 0.5]), np.array([0.0, 0.0, 0.0, 1.0]), np.ones(3), np.zeros(3),
                   np.zeros(3), t > 0.01)


def test_a_batch_round_trips_to_the_same_samples_with_views_not_copies() -> None:
    samples = [imu(round(0.005 * i, 9), float(i)) for i in range(1, 11)]
    batch = M.ImuBatch.of(samples)
    assert batch.header.stamp == 0.05 and batch.stamps.shape == (10,) and batch.specific_force.shape == (10, 3)
    back = M.decode(IMU_KEY, *M.encode(batch))
    got = back.samples()
    assert [s.header.stamp for s in got] == [s.header.stamp for s in samples]
    for a, b in zip(samples, got, strict=True):
        np.testing.assert_array_equal(a.specific_force, b.specific_force)
        assert (a.roll, a.pitch, a.yaw) == (b.roll, b.pitch, b.yaw) and b.header.frame == "body"
        assert type(b.roll) is float
    # the rows are views on the decoded arrays (which are views on the payload): nothing copied per sample
    assert got[3].specific_force.base is not None and not got[3].specific_force.flags.writeable
    tb = M.decode("quadscout/uav1/sim/truth", *M.encode(M.TruthBatch.of([truth(0.005), truth(0.015)])))
    assert [s.armed for s in tb.samples()] == [False, True] and type(tb.samples()[1].armed) is bool


def _wire(batch) -> dict:
    return msgpack.unpackb(M.encode(batch)[0])


def _array(a: np.ndarray) -> dict:
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


@pytest.mark.parametrize(("change", "field", "reason"), [
    (lambda w: w.update(stamps=_array(np.array([0.01, 0.005, 0.015]))), "stamps", "not increasing"),
    (lambda w: w.update(stamps=_array(np.array([0.005, 0.01, 0.02]))), "stamps", "is not header.stamp"),
    (lambda w: w.update(roll=_array(np.zeros(2))), "roll", "2 rows for 3 stamps"),
    (lambda w: w.update(stamps=_array(np.zeros(0)), roll=_array(np.zeros(0))), "stamps", "empty"),
    (lambda w: w.update(specific_force=_array(np.full((3, 3), np.nan))), "specific_force", "NaN"),
    (lambda w: w.update(angular_rate=_array(np.zeros((3, 2)))), "angular_rate", "shape"),
    (lambda w: w["stamps"].update(data=b"\x00" * 7), "stamps", "whole number"),
    (lambda w: w["stamps"].update(data=b"\x00" * 16), "stamps", "elements"),
    (lambda w: w.pop("yaw"), "yaw", "missing"),
])
def test_every_kind_of_bad_batch_is_a_decode_error_naming_key_type_and_field(change, field, reason) -> None:
    w = _wire(M.ImuBatch.of([imu(0.005), imu(0.01), imu(0.015)]))
    change(w)
    with pytest.raises(M.DecodeError) as e:
        M.decode(IMU_KEY, msgpack.packb(w, use_bin_type=True), M.ImuBatch.ENCODING)
    assert (e.value.key, e.value.type_name, e.value.field_name) == (IMU_KEY, "ImuBatch", field)
    assert reason in e.value.reason


def test_a_single_sample_is_not_a_message_of_its_own() -> None:
    with pytest.raises(M.DecodeError, match="Imu.<encoding>: unknown message type"):
        M.decode(IMU_KEY, b"\x80", "application/msgpack;quadscout.Imu/1")
    with pytest.raises(M.DecodeError, match="carries ImuBatch, not TruthBatch"):
        M.decode(IMU_KEY, *M.encode(M.TruthBatch.of([truth(0.005)])))


class _Publisher:
    def __init__(self, sent: list, key: str) -> None:
        self.sent, self.key = sent, key

    def put(self, payload: bytes) -> None:
        self.sent.append((self.key, payload))


class _Session:
    def __init__(self) -> None:
        self.sent: list = []

    def declare_publisher(self, key, **_):
        return _Publisher(self.sent, key)


def test_with_batching_samples_wait_for_flush_and_go_out_as_one_message_per_topic() -> None:
    session = _Session()
    bus = Bus("sensors", "uav1", session)
    bus.batching = True
    for i in range(1, 6):
        bus.publish(K.SENSOR_IMU, imu(0.005 * i))
    bus.publish(K.SENSOR_SONAR, M.Range(M.Header(0.025, 0, "sonar"), 1.0, 0.1, 6.0, 0.3))
    assert [k for k, _ in session.sent] == ["quadscout/uav1/sensor/sonar"]  # the sonar at once, the IMU waits
    changed = imu(0.0275, 1.0)
    bus.publish(K.SENSOR_IMU, changed)
    changed.specific_force[0] = 99.0  # the publisher's own array goes on changing: the batch keeps what was sent
    bus.flush()
    assert len(session.sent) == 2 and bus.last_seqs()[K.SENSOR_IMU] == 1
    batch = M.decode(IMU_KEY, session.sent[1][1], M.ImuBatch.ENCODING)
    assert len(batch.stamps) == 6 and batch.header.seq == 1 and batch.specific_force[-1, 0] == 1.0
    bus.flush()
    assert len(session.sent) == 2  # nothing waiting: nothing sent
    # a sample whose stamp does not follow the waiting ones starts a new batch (a batch's stamps increase)
    bus.publish(K.SENSOR_IMU, imu(0.03))
    bus.publish(K.SENSOR_IMU, imu(0.03))
    bus.flush()
    assert [len(M.decode(IMU_KEY, p, M.ImuBatch.ENCODING).stamps) for _, p in session.sent[2:]] == [1, 1]
    # without batching (no lockstep: a real vehicle) every sample goes out at once, as a batch of one
    bus.batching = False
    bus.publish(K.SENSOR_IMU, imu(0.035))
    assert len(M.decode(IMU_KEY, session.sent[-1][1], M.ImuBatch.ENCODING).stamps) == 1


def test_a_batch_is_handled_as_its_samples_each_at_its_own_release_among_the_other_inputs() -> None:
    """The estimator's order: IMU samples of a batch interleave with a SLAM pose released mid-batch exactly as
    if every sample had come on its own (same subscription order at equal stamps)."""
    counters: dict = defaultdict(int)
    upstreams = {"sensors": Upstream("sensors", 0.0, 0.0), "mapper": Upstream("mapper", 0.15, 0.0)}
    ran: list = []
    q = EventQueue(True, upstreams, lambda key, payload, enc, cls: M.decode(key, payload, enc, cls),
                   defaultdict(int), counters, lambda sub, stamp: None)
    imu_sub = Subscription(0, K.SENSOR_IMU, IMU_KEY, M.ImuBatch, lambda m: ran.append(("imu", m.header.stamp)),
                           "sensors", False, batch=True)
    slam_sub = Subscription(1, K.SLAM_POSE, "quadscout/uav1/slam/pose", M.SlamPose,
                            lambda m: ran.append(("slam", m.header.stamp)), "mapper", False)
    q.take(slam_sub, *M.encode(M.SlamPose(M.Header(0.025, 1), 1.0, 2.0, 0.0, np.eye(3))))  # released at 0.175
    batch = M.ImuBatch.of([imu(round(0.15 + 0.005 * i, 9)) for i in range(1, 11)])  # 0.155 … 0.2
    batch.header.seq = 1
    q.take(imu_sub, *M.encode(batch))
    q.process_until(0.2, lambda now, handler, arg, what: handler(arg))
    assert [k for k, _ in ran] == ["imu"] * 5 + ["slam"] + ["imu"] * 5
    assert ran[4] == ("imu", 0.175) and ran[5] == ("slam", 0.025)
    assert imu_sub.last_seq == 1 and counters["late_messages"] == 0


def test_a_latest_only_batch_subscription_keeps_its_newest_sample() -> None:
    ran: list = []
    q = EventQueue(False, {}, lambda key, payload, enc, cls: M.decode(key, payload, enc, cls), defaultdict(int),
                   defaultdict(int), lambda sub, stamp: None)
    sub = Subscription(0, K.SENSOR_IMU, IMU_KEY, M.ImuBatch, lambda m: ran.append(m.header.stamp), None, True,
                       batch=True)
    q.take(sub, *M.encode(M.ImuBatch.of([imu(0.005), imu(0.01), imu(0.015)])))
    q.process_until(math.inf, lambda now, handler, arg, what: handler(arg))
    assert ran == [0.015]


def test_at_a_report_every_batch_topic_goes_out_carrying_the_report_even_empty() -> None:
    session = _Session()
    bus = Bus("sensors", "uav1", session)
    bus.batching = True
    bus.publish(K.SENSOR_IMU, imu(0.005))
    bus.publish(K.SENSOR_SONAR, M.Range(M.Header(0.005, 0, "sonar"), 1.0, 0.1, 6.0, 0.3))
    bus.flush(progress=0.005)
    first = M.decode(IMU_KEY, session.sent[-1][1], M.ImuBatch.ENCODING)
    assert first.progress == 0.005 and first.seqs == {K.SENSOR_IMU: 1, K.SENSOR_SONAR: 1}
    bus.flush(progress=0.01)  # no sample since: an empty batch still carries the report
    empty = M.decode(IMU_KEY, session.sent[-1][1], M.ImuBatch.ENCODING)
    assert len(empty.stamps) == 0 and empty.samples() == [] and empty.progress == 0.01
    assert empty.header.seq == 2 and empty.seqs[K.SENSOR_IMU] == 2 and bus.last_seqs()[K.SENSOR_IMU] == 2
    # between reports (a batch cut short by a stamp that does not increase) a batch carries no report
    bus.publish(K.SENSOR_IMU, imu(0.015))
    bus.publish(K.SENSOR_IMU, imu(0.015))
    cut = M.decode(IMU_KEY, session.sent[-1][1], M.ImuBatch.ENCODING)
    assert math.isnan(cut.progress) and cut.seqs == {}


def pose(t: float, names: list[str]) -> M.PoseEstimate:
    n = len(names)
    return M.PoseEstimate(M.Header(t), np.array([t, 0.0, 0.6]), np.zeros(3), 0.0, 0.0, 0.1, np.eye(n), names)


def test_a_pose_batch_carries_its_state_names_once_and_checks_each_pose() -> None:
    names = ["x", "y", "z"]
    batch = M.PoseEstimateBatch.of([pose(0.02, names), pose(0.04, names)])
    wire = _wire(batch)
    assert wire["state_names"] == names and wire["covariance"]["shape"] == [2, 3, 3]
    got = M.decode("quadscout/uav1/state/pose", *M.encode(batch)).samples()
    assert [p.state_names for p in got] == [names, names] and got[1].covariance.shape == (3, 3)
    wire["state_names"] = ["x", "y"]  # a covariance of 3 rows for 2 names: the pose's own check
    with pytest.raises(M.DecodeError) as e:
        M.decode("quadscout/uav1/state/pose", msgpack.packb(wire, use_bin_type=True), M.PoseEstimateBatch.ENCODING)
    assert (e.value.type_name, e.value.field_name) == ("PoseEstimateBatch", "covariance")
    # poses naming other states start a batch of their own
    session = _Session()
    bus = Bus("estimator", "uav1", session)
    bus.batching = True
    bus.publish(K.STATE_POSE, pose(0.02, names))
    bus.publish(K.STATE_POSE, pose(0.04, ["x", "y"]))
    bus.flush()
    sent = [M.decode("quadscout/uav1/state/pose", p, M.PoseEstimateBatch.ENCODING) for _, p in session.sent]
    assert [b.state_names for b in sent] == [names, ["x", "y"]]


def test_a_producers_batch_topics_carry_its_reports_before_its_first_sample() -> None:
    """An estimator that has not started yet publishes no pose, but its reports must still reach the services
    that take them from state/pose (else the stack would wait for it forever)."""
    session = _Session()
    bus = Bus("estimator", "uav1", session)
    bus.batching = True
    bus.declare_batches([K.STATE_POSE])
    bus.flush(progress=0.05)
    assert [k for k, _ in session.sent] == ["quadscout/uav1/state/pose"]
    empty = M.decode("quadscout/uav1/state/pose", session.sent[0][1], M.PoseEstimateBatch.ENCODING)
    assert empty.progress == 0.05 and empty.samples() == []
