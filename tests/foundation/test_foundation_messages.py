"""Codec round trips of every message type and every class of bad payload."""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest

from quadscout.common import messages as M

KEY = {cls: f"quadscout/uav1/{topic}" for topic, cls in M.TOPIC_TYPES.items()}
KEY[M.Heartbeat] = "quadscout/uav1/status/mapper"
KEY[M.Progress] = "quadscout/uav1/sync/mapper"
KEY[M.MetricsReport] = "quadscout/uav1/metrics/summary"


def sample(cls: type) -> object:
    """A message of `cls` with non-default, valid values in every field."""
    rng = np.random.default_rng(1)
    kwargs = {}
    for name, kind, spec in cls._FIELDS:
        if kind == M._ARRAY:
            shape = tuple(3 if n is None else n for n in spec.shape)
            kwargs[name] = (rng.normal(size=shape) * 10).astype(spec.dtype)
        elif kind == M._HEADER:
            kwargs[name] = M.Header(12.5, 7, "body" if cls is M.VelocityCommand else "world")
        elif kind in (M._FLOAT, M._FLOAT_ANY):
            kwargs[name] = 1.25
        elif kind == M._INT:
            kwargs[name] = 3
        elif kind == M._BOOL:
            kwargs[name] = True
        elif kind == M._STR:
            kwargs[name] = "navigate" if cls is M.MissionCommand else "x"
        elif kind == M._DICT:
            kwargs[name] = {"a": 1, "b": 2.5, "c": "s", "d": {"e": 1}}
        elif kind == M._STRLIST:
            kwargs[name] = ["x", "y", "z"]
    msg = cls(**kwargs)
    if cls is M.PoseEstimateBatch:  # three poses of the three named states
        msg.covariance = np.stack([np.eye(3)] * 3)
    if cls is M.UwbAnchors:
        msg.anchor_ids = np.arange(3, dtype="<i4")
    if cls is M.LaserScan:
        msg.range_min, msg.range_max, msg.angle_increment = 0.1, 30.0, 0.01
    if cls is M.OccupancyGrid:
        msg.data = rng.integers(-1, 101, size=(4, 5)).astype(np.int8)
    if hasattr(cls, "SAMPLE"):  # a batch: increasing stamps, the newest the header's
        msg.stamps = np.array([12.3, 12.4, 12.5])
    return msg


def assert_equal(a: object, b: object) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y, f.name


@pytest.mark.parametrize("cls", sorted(M.REGISTRY.values(), key=lambda c: c.TYPE), ids=lambda c: c.TYPE)
def test_round_trip_every_type(cls: type) -> None:
    msg = sample(cls)
    payload, enc = M.encode(msg)
    assert enc == f"application/msgpack;quadscout.{cls.TYPE}/{cls.VERSION}"
    back = M.decode(KEY[cls], payload, enc)
    assert type(back) is cls
    assert_equal(msg, back)


def test_every_topic_has_a_type_and_every_type_a_key() -> None:
    assert set(KEY) == set(M.REGISTRY.values())


def test_arrays_travel_little_endian_with_dtype_and_shape() -> None:
    msg = M.UwbAnchors(M.Header(), np.array([1, 2], ">i4"), np.arange(6, dtype=">f8").reshape(2, 3))
    wire = msgpack.unpackb(M.encode(msg)[0])
    assert wire["positions"]["dtype"] == "<f8" and wire["positions"]["shape"] == [2, 3]
    assert np.frombuffer(wire["positions"]["data"], "<f8").tolist() == [0, 1, 2, 3, 4, 5]


def scan_wire() -> tuple[dict, str]:
    msg = M.LaserScan(M.Header(1.0, 1, "laser"), -2.35, 0.0044, 0.1, 30.0, np.ones(1081, np.float32))
    payload, enc = M.encode(msg)
    return msgpack.unpackb(payload), enc


SCAN_KEY = "quadscout/uav1/sensor/scan"


def bad(wire: dict, enc: str, field: str) -> M.DecodeError:
    with pytest.raises(M.DecodeError) as info:
        M.decode(SCAN_KEY, msgpack.packb(wire), enc)
    e = info.value
    assert e.key == SCAN_KEY and e.type_name == "LaserScan" and e.field_name.startswith(field), str(e)
    assert SCAN_KEY in str(e) and "LaserScan" in str(e)
    return e


def test_not_msgpack() -> None:
    with pytest.raises(M.DecodeError, match="not valid msgpack"):
        M.decode(SCAN_KEY, b"\xc1\xc1garbage", M.LaserScan.ENCODING)


def test_truncated() -> None:
    payload, enc = M.encode(M.LaserScan(ranges=np.ones(10, np.float32), range_max=1.0, angle_increment=0.1))
    with pytest.raises(M.DecodeError):
        M.decode(SCAN_KEY, payload[:-7], enc)


def test_truncated_array_data() -> None:
    wire, enc = scan_wire()
    wire["ranges"]["data"] = wire["ranges"]["data"][:-4]
    assert "truncated" in str(bad(wire, enc, "ranges"))


def test_missing_field() -> None:
    wire, enc = scan_wire()
    del wire["range_max"]
    assert "missing" in str(bad(wire, enc, "range_max"))


def test_unknown_field() -> None:
    wire, enc = scan_wire()
    wire["intensity"] = 1.0
    assert "unknown" in str(bad(wire, enc, "intensity"))


def test_wrong_type() -> None:
    wire, enc = scan_wire()
    wire["angle_min"] = "minus two"
    bad(wire, enc, "angle_min")
    wire, enc = scan_wire()
    wire["header"]["seq"] = 1.5
    bad(wire, enc, "header")


def test_wrong_shape_or_dtype() -> None:
    wire, enc = scan_wire()
    wire["ranges"]["dtype"] = "<f8"
    bad(wire, enc, "ranges")
    wire, enc = scan_wire()
    wire["ranges"]["shape"] = [1081, 1]
    bad(wire, enc, "ranges")


def test_nan_and_inf_where_forbidden() -> None:
    wire, enc = scan_wire()
    r = np.ones(1081, np.float32)
    r[5] = np.nan
    wire["ranges"]["data"] = r.tobytes()
    assert "NaN" in str(bad(wire, enc, "ranges"))
    wire, enc = scan_wire()
    wire["angle_min"] = float("inf")
    bad(wire, enc, "angle_min")


def test_other_type_than_the_key_carries() -> None:
    payload, enc = M.encode(M.Range(M.Header(), 1.0, 0.1, 3.0, 0.5))
    with pytest.raises(M.DecodeError, match="carries LaserScan"):
        M.decode(SCAN_KEY, payload, enc)


def test_other_version() -> None:
    wire, _ = scan_wire()
    with pytest.raises(M.DecodeError, match="version 2"):
        M.decode(SCAN_KEY, msgpack.packb(wire), "application/msgpack;quadscout.LaserScan/2")


def test_no_or_foreign_encoding() -> None:
    wire, _ = scan_wire()
    for enc in (None, "", "application/json", "application/msgpack;quadscout.Nope/1"):
        with pytest.raises(M.DecodeError):
            M.decode(SCAN_KEY, msgpack.packb(wire), enc)


def test_cross_field_checks() -> None:
    msg = M.UwbRanges(M.Header(), np.array([1, 2], "<i4"), np.array([1.0]))
    payload, enc = M.encode(msg)
    with pytest.raises(M.DecodeError, match="ranges"):
        M.decode("quadscout/uav1/sensor/uwb", payload, enc)


def test_from_json_validates_like_the_wire() -> None:
    msg = M.from_json(M.VelocityCommand, {"vx": 1, "vy": 0, "vz": 0, "yaw_rate": 0.1})
    assert msg.vx == 1.0 and msg.header.frame == "body"
    with pytest.raises(M.DecodeError, match="frame"):
        M.from_json(M.VelocityCommand, {"vx": 1, "vy": 0, "vz": 0, "yaw_rate": 0, "header": {"frame": "x"}})
    with pytest.raises(M.DecodeError, match="missing"):
        M.from_json(M.ArmCommand, {})
    with pytest.raises(M.DecodeError, match="NaN"):
        M.from_json(M.VelocityCommand, {"vx": float("nan"), "vy": 0, "vz": 0, "yaw_rate": 0})


def test_from_json_fills_the_schema_defaults_or_names_every_missing_field() -> None:
    msg = M.from_json(M.VelocityCommand, {"vx": 0.1}, fill_defaults=True)
    assert (msg.vx, msg.vy, msg.vz, msg.yaw_rate, msg.header.frame) == (0.1, 0.0, 0.0, 0.0, "body")
    assert math.isnan(msg.heading)
    scan = M.from_json(M.LaserScan, {"range_min": 0.1, "range_max": 30.0, "ranges": [1.0]}, fill_defaults=True)
    assert scan.ranges.dtype == np.float32 and scan.header.frame == "laser"
    with pytest.raises(M.DecodeError) as e:
        M.from_json(M.VelocityCommand, {"vx": 0.1})
    assert e.value.field_name == "{vy, vz, yaw_rate}" and "missing fields" in e.value.reason
    with pytest.raises(M.DecodeError) as e:
        M.from_json(M.VelocityCommand, {"vx": 0.1, "vy": 0, "speed": 3, "vz": 0, "yaw_rate": 0, "x": 1})
    assert e.value.field_name == "{speed, x}" and "unknown fields" in e.value.reason
    with pytest.raises(M.DecodeError, match="missing yaw_rate .*; unknown speed"):
        M.from_json(M.VelocityCommand, {"vx": 0.1, "vy": 0, "vz": 0, "speed": 3})
    for bad in ([1, 2], {"header": 3}, {"header": {"stamp": "soon"}}, {"vx": "fast"}):
        with pytest.raises(M.DecodeError):
            M.from_json(M.VelocityCommand, bad, fill_defaults=True)


def test_field_notes_and_describe_come_from_the_schema() -> None:
    notes = M.field_notes(M.OccupancyGrid)
    assert notes["resolution"] == "m per cell" and list(notes) == [n for n, _, _ in M.OccupancyGrid._FIELDS]
    assert M.field_notes(M.Progress)["seqs"].startswith("topic → header.seq")  # the comment lines above it
    text = M.describe(M.SlamPose)
    assert "topics: slam/pose" in text and "zeros [3, 3]" in text and "world, m" in text
    # every field of every type says its unit or meaning, in the schema itself
    for name, cls in M.REGISTRY.items():
        notes = M.field_notes(cls)
        undocumented = [f for f, k, _ in cls._FIELDS if not notes[f] and f != "header"
                        and k in (M._FLOAT, M._FLOAT_ANY, M._ARRAY)]
        assert not undocumented, f"{name}: {undocumented} have no unit comment"
