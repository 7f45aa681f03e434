"""LIDAR: a known box room at a known pose; tilt; floor; walls' height; noise; determinism; backends agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadscout.common.geometry import quat_to_matrix, rpy_to_quat
from quadscout.common.world import load_world
from quadscout.services.sensors.lidar import Lidar
from quadscout.services.sensors.params import LidarParams
from quadscout.services.sensors.raycast import PybulletRaycaster, Raycaster

from ..worlds import room_walls, world_toml, write_world

ROOM = world_toml(
    "box room",
    80.0,
    room_walls(10, 8),
    defaults={"wall_thickness": 0.2, "wall_height": 2.5},
    starts=[{"position": [4.0, 3.0]}],
)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return load_world(str(write_world(tmp_path_factory.mktemp("room"), ROOM, "room.toml")), min_anchors=0)  # geometry only: no UWB


def expected_room_ranges(ox, oy, angles, yaw=0.0):
    """Distances from (ox, oy) to the inner faces x = 0.1, 9.9, y = 0.1, 7.9 along world angle yaw + θ."""
    a = yaw + angles
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (9.9 - ox) / c, np.where(c < 0, (0.1 - ox) / c, np.inf))
        ty = np.where(s > 0, (7.9 - oy) / s, np.where(s < 0, (0.1 - oy) / s, np.inf))
    return np.minimum(tx, ty)


def test_scan_matches_room_within_noise(room):
    lidar = Lidar(Raycaster(room), LidarParams())
    pos = np.array([4.0, 3.0, 1.2])
    yaw = 0.3
    q = rpy_to_quat(0.0, 0.0, yaw)
    scan = lidar.scan(pos, q, np.random.default_rng(1))
    assert len(scan.ranges) == 1081 and scan.ranges.dtype == np.float32
    assert scan.angle_min == pytest.approx(-math.radians(135))
    assert scan.angle_increment == pytest.approx(math.radians(0.25))
    exp = expected_room_ranges(4.0, 3.0, lidar.angles, yaw)
    err = scan.ranges - exp
    assert abs(err.mean()) < 0.002 and 0.008 < err.std() < 0.012  # sigma 0.01 m
    assert np.abs(err).max() < 0.06
    # noise-free: exact
    assert np.allclose(lidar.true_ranges(pos, q), exp, atol=1e-9)


def expected_tilted(o, dirs, wall_top=2.5):
    """Exact first hit in the 10 x 8 room (inner faces 0.1 / 9.9 / 0.1 / 7.9, walls 2.5 m) with a floor."""
    out = np.full(len(dirs), np.inf)
    for i, d in enumerate(dirs):
        ts = []
        for axis, lo, hi in ((0, 0.1, 9.9), (1, 0.1, 7.9)):
            if d[axis] > 0:
                ts.append((hi - o[axis]) / d[axis])
            elif d[axis] < 0:
                ts.append((lo - o[axis]) / d[axis])
        t_face = min(ts)
        t_floor = -o[2] / d[2] if d[2] < 0 else np.inf
        if t_floor < t_face:
            out[i] = t_floor
        elif o[2] + t_face * d[2] <= wall_top:
            out[i] = t_face
        # else: over the wall, rising: no return
    return out


def check_tilt(room, seed):
    rng = np.random.default_rng(seed)
    lidar = Lidar(Raycaster(room), LidarParams(sigma=0.0))
    roll, pitch, yaw = rng.uniform(-0.35, 0.35), rng.uniform(-0.35, 0.35), rng.uniform(-3, 3)
    q = rpy_to_quat(roll, pitch, yaw)
    pos = np.array([rng.uniform(2, 8), rng.uniform(2, 6), rng.uniform(0.6, 2.3)])
    R = quat_to_matrix(q)
    o = pos + R @ np.array([0.0, 0.0, -0.097])
    th = lidar.angles
    dirs = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1) @ R.T
    exp = expected_tilted(o, dirs)
    t = lidar.true_ranges(pos, q)
    assert np.array_equal(np.isinf(t), np.isinf(exp))
    fin = np.isfinite(exp)
    assert np.allclose(t[fin], exp[fin], atol=1e-9)
    # the tilts are large enough that beams reach the floor or leave over the walls
    return bool(np.isinf(exp).any() or (np.abs(o[2] + exp[fin] * dirs[fin, 2]) < 1e-6).any())


def test_tilt_shifts_scan_exactly(room):
    """Tilted, the plane dips to the floor on one side and rises (over the walls) on the other: every beam
    equals the analytic first hit (walls of finite height, floor) for random poses and tilts up to 20°."""
    interesting = [check_tilt(room, seed) for seed in range(8)]
    assert sum(interesting) >= 4


def test_pitch_forward_beam_to_floor(room):
    lidar = Lidar(Raycaster(room), LidarParams(sigma=0.0), mount=[0.0, 0.0, 0.0])
    h, phi = 1.0, math.radians(10.0)
    pos = np.array([2.0, 4.0, h])
    i_fwd = int(np.argmin(np.abs(lidar.angles)))
    i_left = int(np.argmin(np.abs(lidar.angles - math.pi / 2)))
    t0 = lidar.true_ranges(pos, rpy_to_quat(0, 0, 0))
    t = lidar.true_ranges(pos, rpy_to_quat(0, phi, 0))  # +pitch = nose down (FLU)
    assert t0[i_fwd] == pytest.approx(9.9 - 2.0)
    assert t[i_fwd] == pytest.approx(h / math.sin(phi))  # the floor at 5.76 m, before the wall at 7.9 m
    assert t[i_left] == pytest.approx(t0[i_left])  # the pitch axis: unchanged
    # nose up 25° high in the room: the rear beams dip, the front ones leave over the wall → range_max
    scan = lidar.scan(
        np.array([5.0, 4.0, 2.3]), rpy_to_quat(0, math.radians(-25), 0), np.random.default_rng(0)
    )
    assert scan.ranges[i_fwd] == 30.0


def test_mount_offset_under_the_body(tmp_path):
    """A box top at 1.0 m: the body at 1.05 m sees over it, the laser 0.097 m under the body hits it."""
    text = world_toml(
        "b",
        1,
        boxes=[{"center": [3.0, 0.0], "size": [1.0, 4.0], "height": 1.0}],
        cylinders=[{"center": [-2.0, 0.0], "radius": 0.1, "height": 0.1}],
        starts=[{"position": [0.0, 0.0]}],
    )
    w = load_world(str(write_world(tmp_path, text, "b.toml")), min_anchors=0)
    q = rpy_to_quat(0, 0, 0)
    pos = np.array([0.0, 0.0, 1.05])
    i = 540
    under = Lidar(Raycaster(w), LidarParams(sigma=0.0)).true_ranges(pos, q)
    level = Lidar(Raycaster(w), LidarParams(sigma=0.0), mount=[0.0, 0.0, 0.0]).true_ranges(pos, q)
    assert under[i] == pytest.approx(2.5) and np.isinf(level[i])


def test_same_seed_same_scan(room):
    lidar = Lidar(Raycaster(room), LidarParams())
    q = rpy_to_quat(0, 0, 0)
    a = lidar.scan(np.array([4.0, 3.0, 1.0]), q, np.random.default_rng(7)).ranges
    b = lidar.scan(np.array([4.0, 3.0, 1.0]), q, np.random.default_rng(7)).ranges
    c = lidar.scan(np.array([4.0, 3.0, 1.0]), q, np.random.default_rng(8)).ranges
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_too_close_reads_zero(room):
    lidar = Lidar(Raycaster(room), LidarParams(sigma=0.0), mount=[0.0, 0.0, 0.0])
    s = lidar.scan(np.array([9.85, 4.0, 1.0]), rpy_to_quat(0, 0, 0), np.random.default_rng(0))
    assert s.ranges[int(np.argmin(np.abs(lidar.angles)))] == 0.0  # 0.05 m < range_min


def test_cylinders_boxes_and_backends_agree():
    w = load_world("map2_obstacles")
    rc, pb = Raycaster(w), PybulletRaycaster(w)
    try:
        rng = np.random.default_rng(3)
        for _ in range(20):
            o = np.array([rng.uniform(1, 36), rng.uniform(1, 21), rng.uniform(0.3, 2.8)])
            d = rng.normal(size=(300, 3))
            d[:, 2] *= 0.3
            d /= np.linalg.norm(d, axis=1)[:, None]
            a, b = rc.cast(o, d, 30.0), pb.cast(o, d, 30.0)
            fin = np.isfinite(a) & np.isfinite(b)
            # pybullet uses a collision margin on some shapes; ranges agree to a few mm
            assert (np.isfinite(a) != np.isfinite(b)).mean() < 0.01
            assert (
                np.median(np.abs(a[fin] - b[fin])) < 1e-3
                and np.percentile(np.abs(a[fin] - b[fin]), 99) < 0.05
            )
    finally:
        pb.close()


def test_cylinder_exact():
    import tempfile
    import textwrap
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "c.toml"
        p.write_text(
            textwrap.dedent("""
            name = "c"
            floor_area = 1
            [[cylinders]]
            center = [5.0, 0.0]
            radius = 0.5
            height = 1.0
            [[boxes]]
            center = [0.0, 5.0]
            size = [2.0, 1.0]
            height = 1.0
            yaw_deg = 90
            z = 0.5
            [[starts]]
            position = [0.0, 0.0]
        """)
        )
        w = load_world(str(p), min_anchors=0)
    rc = Raycaster(w)
    o = np.array([0.0, 0.0, 0.75])
    d = np.array([[1, 0, 0], [0, 1, 0], [0, 1, 0.2], [1, 0.1, 0]], dtype=float)
    d /= np.linalg.norm(d, axis=1)[:, None]
    t = rc.cast(o, d, 30.0)
    assert t[0] == pytest.approx(4.5)
    assert t[1] == pytest.approx(4.0)  # rotated box: 1 m along y after 90° → faces at y = 4 and 6
    # rising beam: at y = 4 it is at z = 0.75 + 0.2 * 4 = 1.55 > 1.5 (the box's top): over it, no return
    assert np.isinf(t[2])
    # a beam 0.1 rad off the axis: |(t cos a - 5, t sin a)| = 0.5 → the nearer root
    a = math.atan2(0.1, 1.0)
    b2 = 5 * math.cos(a)
    assert t[3] == pytest.approx(b2 - math.sqrt(b2 * b2 - 25 + 0.25))
    assert np.isinf(rc.cast(np.array([0.0, 0.0, 1.6]), d[:1], 30.0))[0]  # over the cylinder (top at 1.0): no
