import math

import numpy as np
import pytest

from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams
from quadscout.services.mapper.scan import project_scan, validate_scan


def test_validate_rejects_bad_scans():
    a = np.linspace(-1, 1, 10)
    with pytest.raises(ValueError, match="expected 12"):
        validate_scan(np.ones(10), a, expected_beams=12)
    with pytest.raises(ValueError, match="NaN"):
        validate_scan(np.r_[np.ones(9), np.nan], a)
    with pytest.raises(ValueError, match="angle spec gives 9 angles for 10"):
        validate_scan(np.ones(10), a[:9])
    with pytest.raises(ValueError, match="monotonic"):
        validate_scan(np.ones(10), np.r_[a[:5], a[4], a[6:]])
    with pytest.raises(ValueError, match="more than one turn"):
        validate_scan(np.ones(10), np.linspace(0, 7.0, 10))
    with pytest.raises(ValueError, match="negative"):
        validate_scan(-np.ones(10), a)
    r, aa = validate_scan(np.r_[np.ones(9), np.inf], a)  # inf = no return is fine
    assert r.dtype == np.float64 and aa.shape == (10,)


def test_mapper_drops_bad_scan_without_changing_state(hokuyo_angles, room):
    m = Mapper(expected_beams=1081)
    pose0 = np.array([2.0, 1.5, 0.0])
    m.process_scan(room(pose0, hokuyo_angles), hokuyo_angles, pose0)
    before = m.occupancy()[1].copy()
    bad = room(pose0, hokuyo_angles)
    bad[5] = np.nan
    with pytest.raises(ValueError):
        m.process_scan(bad, hokuyo_angles, pose0)
    with pytest.raises(ValueError):
        m.process_scan(bad[:1000], hokuyo_angles[:1000], pose0)
    with pytest.raises(ValueError):
        m.process_scan(room(pose0, hokuyo_angles), hokuyo_angles, [np.nan, 0, 0])
    assert m.n_scans == 1 and np.array_equal(before, m.occupancy()[1])


def test_level_scan_is_unchanged():
    r = np.array([1.0, 2.0, 3.0])
    a = np.array([-0.5, 0.0, 0.5])
    x, y, o = project_scan(r, a)
    assert np.allclose(x, r * np.cos(a)) and np.allclose(y, r * np.sin(a)) and np.allclose(o, 0)


def test_tilt_projection():
    # pitch nose-down by 5 deg (positive pitch about +y turns +x towards -z); the forward beam shortens by cos
    pitch = math.radians(5.0)
    r = np.array([2.0, 2.0])
    a = np.array([0.0, math.pi / 2])
    x, y, _ = project_scan(r, a, roll=0.0, pitch=pitch, height=5.0, floor_margin=0.0, wall_height=10.0)
    assert x[0] == pytest.approx(2.0 * math.cos(pitch)) and y[0] == pytest.approx(0.0, abs=1e-12)
    assert x[1] == pytest.approx(0.0, abs=1e-12) and y[1] == pytest.approx(
        2.0
    )  # the side beam is on the axis
    # roll 10 deg: the side beam shortens, the forward one not
    roll = math.radians(10.0)
    x, y, _ = project_scan(r, a, roll=roll, height=5.0, floor_margin=0.0, wall_height=10.0)
    assert x[0] == pytest.approx(2.0) and y[1] == pytest.approx(2.0 * math.cos(roll))


def test_floor_hits_are_dropped():
    # sensor 0.5 m above the floor, pitched 10 deg nose-down: the floor is seen straight ahead at 0.5/sin(10)
    # = 2.88 m
    pitch = math.radians(10.0)
    a = np.radians(np.linspace(-90, 90, 181))
    r_floor = 0.5 / (math.sin(pitch) * np.cos(a).clip(1e-3))  # range to the floor along each beam
    r = np.where(r_floor < 30.0, r_floor, np.inf)
    x, y, _ = project_scan(r, a, pitch=pitch, height=0.5, range_max=30.0)
    assert x.size == 0  # every beam that returned hit the floor
    # a wall at 2 m ahead is above the floor there (z = -2 sin 10 = -0.35 > -0.5 + 0.15): kept
    x, y, _ = project_scan(np.array([2.0]), np.array([0.0]), pitch=pitch, height=0.5)
    assert x.size == 1
    # pitched up 20 deg, a hit 8 m out is 2.7 m above the sensor: over 2.5 m walls, dropped
    x, y, _ = project_scan(
        np.array([8.0, 3.0]), np.array([0.0, 0.0]), pitch=-math.radians(20), height=0.5, wall_height=2.5
    )
    assert x.size == 1 and x[0] == pytest.approx(3.0 * math.cos(math.radians(20)))


def tilted_ranges(room, pose, angles, roll, pitch, height):
    """Ranges of a tilted LIDAR at `height` over a flat floor in the room: the wall (2D ray cast on the
    horizontal projection of the beam) or the floor, whichever is nearer."""
    from quadscout.common.geometry import rpy_to_matrix

    R = rpy_to_matrix(roll, pitch, 0.0)
    d = R @ np.vstack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
    horiz = np.hypot(d[0], d[1])
    yaw_h = np.arctan2(d[1], d[0])
    r_wall = room(pose, yaw_h) / horiz  # the wall is vertical: the beam reaches it after r_h / |d_xy|
    with np.errstate(divide="ignore"):
        r_floor = np.where(d[2] < 0, height / -d[2], np.inf)
    return np.minimum(r_wall, r_floor)


def test_tilted_flight_maps_no_floor(room, room_segments, hokuyo_angles):
    rng = np.random.default_rng(3)
    m = Mapper(MapperParams(), lidar_z=0.0)  # the ray caster puts the LIDAR at the body origin
    errs = []
    floor_hits = 0
    for k in range(60):
        true = np.array([1.0 + 0.1 * k, 1.2 + 0.02 * k, 0.2])
        # rolled 5-9 deg right: the left beams see the floor 3.2-5.7 m away, before the left wall
        roll, pitch = math.radians(rng.uniform(-9, -5)), math.radians(rng.uniform(-2, 2))
        r = tilted_ranges(room, true, hokuyo_angles, roll, pitch, 0.5)
        floor_hits += int((r < room(true, hokuyo_angles) - 0.3).sum())
        prior = true + rng.normal(0, [0.03, 0.03, 0.01])
        est, _ = m.process_scan(r, hokuyo_angles, prior if k else true, roll, pitch, height=0.5)
        errs.append(math.hypot(est[0] - true[0], est[1] - true[1]))
    assert np.mean(errs) < 0.03 and max(errs) < 0.06
    # none of the floor may be in the map as an obstacle: the occupied cells are all within 15 cm of a wall
    assert floor_hits > 100
    spec, occ = m.occupancy()
    iy, ix = np.nonzero(occ >= 65)
    x, y = spec.cell_to_world(ix, iy)
    dist = np.full(x.shape, np.inf)
    for (ax, ay), (bx, by) in room_segments:
        ex, ey = bx - ax, by - ay
        t = np.clip(((x - ax) * ex + (y - ay) * ey) / (ex * ex + ey * ey), 0, 1)
        dist = np.minimum(dist, np.hypot(x - ax - t * ex, y - ay - t * ey))
    assert x.size > 200 and dist.max() < 0.15, dist.max()
