"""IMU, sonar, UWB and the suite: physics of each reading, noise levels, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadscout.common.geometry import GRAVITY, rpy_to_quat
from quadscout.common.world import load_world
from quadscout.services.sensors.imu import Imu
from quadscout.services.sensors.params import ImuParams, SensorsParams, SonarParams, UwbParams
from quadscout.services.sensors.raycast import Raycaster
from quadscout.services.sensors.sonar import Sonar
from quadscout.services.sensors.suite import SensorSuite
from quadscout.services.sensors.uwb import Uwb, anchor_table

from ..worlds import room_walls, wall, world_toml, write_world

LEVEL = np.array([0.0, 0.0, 0.0, 1.0])

# a 10 x 8 room split by a wall at x = 5 (door at its north end), a crate and an anchor on each side
WORLD = world_toml(
    "two rooms",
    80.0,
    [*room_walls(10, 8), wall((5, 0), (5, 6))],
    boxes=[{"center": [2.0, 2.0], "size": [1.0, 1.0], "height": 0.6}],
    cylinders=[{"center": [8.0, 2.0], "radius": 0.5, "height": 0.4}],
    anchors={1: [1.0, 1.0, 2.0], 2: [9.0, 1.0, 2.0], 7: [9.0, 7.0, 2.0]},
    starts=[{"position": [3.0, 4.0]}],
)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return load_world(str(write_world(tmp_path_factory.mktemp("w"), WORLD, "two_rooms.toml")))


# ---- IMU ---------------------------------------------------------------------------------------


def test_imu_at_rest_reads_plus_g_on_z():
    imu = Imu(np.random.default_rng(0), ImuParams())
    s = np.array([imu.sample(np.zeros(3), np.zeros(3), LEVEL, 0.005).specific_force for _ in range(2000)])
    m = s.mean(axis=0)
    # mean = +g on z, plus the turn-on bias (0.1962 m/s² 1 sigma), white noise 0.004/sqrt(0.005) = 0.057
    assert m[2] == pytest.approx(GRAVITY, abs=0.8)
    assert np.allclose(m - imu.accel_bias, [0, 0, GRAVITY], atol=0.02)
    assert s.std(axis=0) == pytest.approx(np.full(3, 0.004 / math.sqrt(0.005)), rel=0.1)


def test_imu_noise_free_is_exact_in_body_frame():
    p = ImuParams(
        gyro_noise_density=0,
        gyro_bias_random_walk=0,
        gyro_turn_on_bias_sigma=0,
        accel_noise_density=0,
        accel_bias_random_walk=0,
        accel_turn_on_bias_sigma=0,
        attitude_sigma=0,
        attitude_noise=0,
        yaw_drift_rate_sigma=0,
        yaw_random_walk=0,
    )
    imu = Imu(np.random.default_rng(0), p)
    roll, pitch, yaw = 0.2, -0.1, 1.0
    q = rpy_to_quat(roll, pitch, yaw)
    a_w = np.array([1.0, -2.0, 0.5])
    w_b = np.array([0.1, 0.2, -0.3])
    s = imu.sample(a_w, w_b, q, 0.005)
    from quadscout.common.geometry import rpy_to_matrix

    R = rpy_to_matrix(roll, pitch, yaw)
    assert np.allclose(s.specific_force, R.T @ (a_w + [0, 0, GRAVITY]))
    assert np.allclose(s.angular_rate, w_b)
    assert (s.roll, s.pitch, s.yaw) == pytest.approx((roll, pitch, yaw))
    # free fall reads zero
    assert np.allclose(imu.sample(np.array([0, 0, -GRAVITY]), w_b, q, 0.005).specific_force, 0, atol=1e-12)


def test_ahrs_roll_pitch_bounded_yaw_drifts():
    imu = Imu(np.random.default_rng(4), ImuParams())
    q = rpy_to_quat(0.1, -0.05, 0.5)
    errs = []
    for _ in range(200 * 120):  # 2 minutes at 200 Hz
        s = imu.sample(np.zeros(3), np.zeros(3), q, 0.005)
        errs.append((s.roll - 0.1, s.pitch + 0.05, s.yaw - 0.5))
    e = np.array(errs)
    assert np.abs(e[:, :2]).max() < math.radians(2.0)  # bounded (sigma 0.3°)
    # yaw: the drift rate (sigma 1°/min) and random walk: after 2 min typically > 0.1°, and it moves
    assert abs(e[-1, 2] - e[0, 2]) > math.radians(0.05)
    assert abs(e[-200:, 2].mean()) > abs(e[:200, 2].mean())


def test_imu_bias_wanders_slowly():
    imu = Imu(np.random.default_rng(1), ImuParams())
    b0 = imu.gyro_bias.copy()
    for _ in range(200 * 10):
        imu.sample(np.zeros(3), np.zeros(3), LEVEL, 0.005)
    d = np.abs(imu.gyro_bias - b0)
    # random walk 3.88e-5 rad/s²/√Hz over 10 s → ~1.2e-4 rad/s: moved, but far less than the white noise
    assert (d > 0).all() and d.max() < 1e-3


# ---- sonar -------------------------------------------------------------------------------------


def test_sonar_floor_obstacle_tilt_and_limits(world):
    rc = Raycaster(world)
    p = SonarParams(sigma=0.0, resolution=0.0)
    sonar = Sonar(rc, p, mount=[0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    assert sonar.measure(np.array([3.5, 4.0, 1.5]), LEVEL, rng).range == pytest.approx(1.5)
    # over the crate (top at 0.6 m)
    assert sonar.measure(np.array([2.0, 2.0, 1.5]), LEVEL, rng).range == pytest.approx(0.9)
    # over the cylinder (top at 0.4 m)
    assert sonar.measure(np.array([8.0, 2.0, 1.5]), LEVEL, rng).range == pytest.approx(1.1)
    # tilted 5° (inside the 10° half cone) the nearest echo is still the vertical: h
    q5 = rpy_to_quat(math.radians(5), 0, 0)
    assert sonar.measure(np.array([3.5, 4.0, 1.5]), q5, rng).range == pytest.approx(1.5, abs=0.01)
    # tilted 25°: the rim's nearest ray is at 15° from vertical: h / cos 15°
    q25 = rpy_to_quat(0, math.radians(25), 0)
    r25 = sonar.measure(np.array([3.5, 4.0, 1.5]), q25, rng).range
    assert r25 == pytest.approx(1.5 / math.cos(math.radians(15)), rel=0.01)
    # limits: too close reads min_range, too far (no echo) reads max_range
    assert sonar.measure(np.array([3.5, 4.0, 0.05]), LEVEL, rng).range == pytest.approx(p.min_range)
    assert sonar.measure(np.array([3.5, 4.0, 9.0]), LEVEL, rng).range == pytest.approx(p.max_range)


def test_sonar_a_face_beside_the_vehicle_echoes_only_in_the_harsher_model(world):
    """0.1 m north of the crate's north face (y = 2.5; top 0.6 m) at 1 m: the cone's rim ray toward the crate
    meets the face at grazing incidence, 0.43 m up, at 0.1 / sin 10° = 0.576 m. A smooth face sends that pulse
    away (specular reflection), so the sonar reads the floor; with side_echoes it reads the face."""
    rng = np.random.default_rng(0)
    beside = np.array([2.0, 2.6, 1.0])
    specular = Sonar(Raycaster(world), SonarParams(sigma=0.0, resolution=0.0), mount=[0.0, 0.0, 0.0])
    harsh = Sonar(Raycaster(world), SonarParams(sigma=0.0, resolution=0.0, side_echoes=True), mount=[0.0, 0.0, 0.0])
    assert harsh.measure(beside, LEVEL, rng).range == pytest.approx(0.1 / math.sin(math.radians(10)), abs=1e-6)
    assert specular.measure(beside, LEVEL, rng).range == pytest.approx(1.0, abs=1e-6)
    # over the crate's edge (its top under the rim) both read the top: horizontal surfaces echo
    edge = np.array([2.0, 2.55, 1.0])
    top = 0.4 / math.cos(math.radians(10))
    assert specular.measure(edge, LEVEL, rng).range == pytest.approx(top, abs=1e-6)
    assert harsh.measure(edge, LEVEL, rng).range == pytest.approx(top, abs=1e-6)
    # beside a wall (the north wall's inner face at y = 8 - 0.1 for 0.2 m walls): the floor, not the wall
    by_the_wall = np.array([3.0, 7.8, 1.0])
    assert harsh.measure(by_the_wall, LEVEL, rng).range < 0.9
    assert specular.measure(by_the_wall, LEVEL, rng).range == pytest.approx(1.0, abs=1e-6)


def test_sonar_noise_and_quantisation(world):
    sonar = Sonar(Raycaster(world), SonarParams(), mount=[0.0, 0.0, 0.0])
    rng = np.random.default_rng(2)
    r = np.array([sonar.measure(np.array([3.5, 4.0, 1.0]), LEVEL, rng).range for _ in range(300)])
    q = r / 0.0254
    assert np.allclose(q, np.round(q), atol=1e-9)
    assert abs(r.mean() - 1.0) < 0.02


# ---- UWB ---------------------------------------------------------------------------------------


def test_uwb_nlos_bias_exactly_when_a_wall_is_in_between(world):
    rc = Raycaster(world)
    uwb = Uwb(world, rc, UwbParams(sigma_los=0.0, sigma_nlos=0.0, dropout=0.0), mount=[0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    ids, pos = anchor_table(world)
    assert list(ids) == [1, 2, 7]
    for x, y in [(2.5, 4.0), (3.0, 6.5), (7.0, 4.0), (5.0, 7.0), (1.5, 4.0), (9.5, 4.0)]:
        p = np.array([x, y, 1.0])
        r = uwb.measure(p, LEVEL, rng)
        d = np.linalg.norm(pos - p, axis=1)
        # the segment to an anchor is blocked iff it crosses the plane x = 5 below the wall's end (y 6.1)
        # (no point is chosen near the end, where the wall's 0.2 m thickness would matter)
        seen = 0
        for aid, rr in zip(r.anchor_ids, r.ranges, strict=True):
            k = list(ids).index(aid)
            a = pos[k]
            blocked = False
            if (p[0] - 5.0) * (a[0] - 5.0) < 0:
                s = (5.0 - p[0]) / (a[0] - p[0])
                blocked = p[1] + s * (a[1] - p[1]) <= 6.1
            err = rr - d[k]
            if blocked:
                assert 0.2 <= err <= 0.5, (x, y, aid, err)
            else:
                assert err == pytest.approx(0.0, abs=1e-12), (x, y, aid, err)
            seen += blocked
        assert len(r.ranges) == 3


def test_uwb_los_noise_range_limit_and_dropout(world):
    rc = Raycaster(world)
    p = np.array([7.0, 4.0, 1.0])  # right room: anchors 2 and 7 in LOS, 1 behind the wall
    uwb = Uwb(world, rc, UwbParams(dropout=0.0))
    rng = np.random.default_rng(3)
    rs = np.array([uwb.measure(p, LEVEL, rng).ranges for _ in range(2000)])
    d, los = uwb.line_of_sight(p, LEVEL)
    assert list(los) == [False, True, True]
    err = rs - d
    assert err[:, 1:].std() == pytest.approx(0.1, rel=0.1) and abs(err[:, 1:].mean()) < 0.01
    assert 0.3 < err[:, 0].mean() < 0.4 and err[:, 0].std() == pytest.approx(
        math.sqrt(0.3**2 + 0.3**2 / 12), rel=0.1
    )
    short = Uwb(world, rc, UwbParams(max_range=5.0, dropout=0.0))
    assert list(short.measure(p, LEVEL, rng).anchor_ids) == [2, 7]  # anchor 1 is 6.7 m away
    drop = Uwb(world, rc, UwbParams(dropout=0.3))
    n = sum(len(drop.measure(p, LEVEL, rng).ranges) for _ in range(1000))
    assert n / 3000 == pytest.approx(0.7, abs=0.04)


# ---- suite -------------------------------------------------------------------------------------


def run_suite(world, seed):
    s = SensorSuite(world, SensorsParams(), seed=seed)
    out = []
    for k in range(60):
        t = k * 0.005
        pos = np.array([3.0 + 0.01 * k, 4.0, 1.0])
        q = rpy_to_quat(0.02, 0.05, 0.01 * k)
        for name in s.due(t):
            if name == "imu":
                out.append(s.imu(t, np.zeros(3), np.zeros(3), q).specific_force)
            elif name == "scan":
                out.append(s.scan(pos, q).ranges)
            elif name == "sonar":
                out.append(np.array([s.sonar(pos, q).range]))
            else:
                out.append(s.uwb(pos, q).ranges)
    return out


def test_same_seed_same_output(world):
    a, b, c = run_suite(world, 5), run_suite(world, 5), run_suite(world, 6)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_schedule_rates(world):
    s = SensorSuite(world, seed=0)
    counts = dict.fromkeys(("imu", "scan", "sonar", "uwb"), 0)
    for k in range(2000):  # 10 s of sim time at 200 Hz
        for name in s.due(k * 0.005):
            counts[name] += 1
    assert counts == {"imu": 2000, "scan": 400, "sonar": 200, "uwb": 100}
    s2 = SensorSuite(world, seed=0)
    assert s2.due(1.0) == ["imu", "scan", "sonar", "uwb"] and s2.due(1.001) == []  # a late start fires once
    ids, pos = s2.anchors()
    assert list(ids) == [1, 2, 7] and pos.shape == (3, 3)
