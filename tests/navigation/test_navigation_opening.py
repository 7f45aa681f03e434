"""Opening detection (eqs. 3.45-3.47, the target), eq. 3.48, eq. 3.49 and the ending, on hand-made scans."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_navigation_wall_world import ANGLES, scan_of  # noqa: E402

from quadscout.services.navigation.opening import (  # noqa: E402
    OpeningExplorer,
    ProgressMonitor,
    avoidance_velocity,
    detect_openings,
    forward_speed,
)
from quadscout.services.navigation.params import OpeningParams  # noqa: E402

ROOM = [((-6, -6), (6, -6)), ((6, -6), (6, 6)), ((6, 6), (-6, 6)), ((-6, 6), (-6, -6))]
PARTITION = [((2.0, -6.0), (2.0, 0.5))]  # its end (2, 0.5) is the corner; the far wall x = 6 behind it


def test_opening_corner_and_target_known_gap():
    p = OpeningParams()
    ops = detect_openings(scan_of(ROOM + PARTITION), ANGLES, (0.0, 0.0, 0.0), p)
    o = ops[0]
    th_c = math.atan2(0.5, 2.0)
    assert o.corner == pytest.approx((2.0, 0.5), abs=0.03)  # eqs. 3.46-3.47
    assert o.corner_range == pytest.approx(math.hypot(2.0, 0.5), abs=0.02)
    assert o.corner_angle == pytest.approx(th_c, abs=math.radians(0.3))
    far = 6.0 / math.cos(th_c)
    assert o.ratio == pytest.approx(far / o.corner_range, rel=0.02)  # eq. 3.45
    # Target: mean of the two sides' ranges, 10° past the corner into the opening (to the left here).
    d_t = 0.5 * (o.corner_range + far)
    th_t = th_c + math.radians(10.0)
    assert o.target_range == pytest.approx(d_t, rel=0.02)
    assert o.target_angle == pytest.approx(th_t, abs=math.radians(0.3))
    assert o.target == pytest.approx((d_t * math.cos(th_t), d_t * math.sin(th_t)), abs=0.05)
    assert len(ops) == 1  # a closed room has no other jump


def test_opening_world_pose_eqs_3_46_3_47():
    pose = (-1.0, -2.0, 0.7)
    o = detect_openings(scan_of(ROOM + PARTITION, pose), ANGLES, pose, OpeningParams())[0]
    assert o.corner == pytest.approx((2.0, 0.5), abs=0.04)
    x, y, yaw = pose
    assert o.corner[0] == pytest.approx(x + o.corner_range * math.cos(yaw + o.corner_angle))
    assert o.corner[1] == pytest.approx(y + o.corner_range * math.sin(yaw + o.corner_angle))


def test_opening_mirror_side_and_threshold():
    mirrored = [((2.0, 6.0), (2.0, -0.5))]  # corner at (2, -0.5): the opening is to its right
    o = detect_openings(scan_of(ROOM + mirrored), ANGLES, (0.0, 0.0, 0.0), OpeningParams())[0]
    assert o.corner == pytest.approx((2.0, -0.5), abs=0.03)
    assert o.target_angle < o.corner_angle  # 10° to the right, into the opening
    assert detect_openings(scan_of(ROOM + PARTITION), ANGLES, (0, 0, 0), OpeningParams(min_ratio=5.0)) == []


def test_target_is_kept_inside_seen_free_space():
    p = OpeningParams(max_target_distance=3.0)
    o = detect_openings(scan_of(ROOM + PARTITION), ANGLES, (0.0, 0.0, 0.0), p)[0]
    assert o.target_range == pytest.approx(3.0)


def test_forward_speed_eq_3_48():
    p = OpeningParams(k0=0.1, kp=0.3, max_forward_speed=10.0)
    assert forward_speed(8.0, p) == pytest.approx(0.1 + 0.3 * 2.0)
    assert forward_speed(0.0, p) == pytest.approx(0.1)
    assert forward_speed(1000.0, OpeningParams(max_forward_speed=0.7)) == 0.7


def test_potential_field_repulsion_direction_eq_3_49():
    left = scan_of([((-20.0, 0.5), (20.0, 0.5))])
    vx, vy = avoidance_velocity(left, ANGLES, k=0.001, influence=1.2, max_speed=10.0)
    # Pushed right, away from the left wall (a little back too: the 270° scan sees more wall ahead).
    assert vy < 0.0 and abs(vx) < 0.15 * abs(vy)
    ahead = scan_of([((0.6, -20.0), (0.6, 20.0))])
    vx, vy = avoidance_velocity(ahead, ANGLES, k=0.001, influence=1.2, max_speed=10.0)
    assert vx < 0.0 and abs(vy) < 0.05 * abs(vx)
    # Magnitude: sum of K / r_i over the beams in range, projected.
    r = ahead[np.isfinite(ahead) & (ahead < 1.2)]
    a = ANGLES[np.isfinite(ahead) & (ahead < 1.2)]
    assert vx == pytest.approx(-np.sum(0.001 / r * np.cos(a)))
    # Nearer walls push harder; far walls (beyond influence) not at all; the cap holds.
    nearer = scan_of([((0.4, -20.0), (0.4, 20.0))])
    assert avoidance_velocity(nearer, ANGLES, 0.001, 1.2, 10.0)[0] < vx
    assert avoidance_velocity(scan_of(ROOM), ANGLES, 0.001, 1.2, 10.0) == (0.0, 0.0)
    assert math.hypot(*avoidance_velocity(nearer, ANGLES, 0.001, 1.2, 0.2)) == pytest.approx(0.2)


def test_explorer_faces_and_flies_to_target():
    ex = OpeningExplorer()
    req, st = ex.step(0.0, (0.0, 0.0, 0.0), scan_of(ROOM + PARTITION), ANGLES)
    tx, ty = st.target
    assert req.heading == pytest.approx(math.atan2(ty, tx)) and req.frame == "body"
    assert req.vx > 0.0 and req.vy > 0.0  # towards the target, ahead-left
    assert st.state == "exploring" and not st.done


def test_explorer_no_opening_ends_done():
    # A closed circular room seen from its centre: all ranges 4 m.
    ex = OpeningExplorer()
    req, st = ex.step(0.0, (0.0, 0.0, 0.0), np.full(1081, 4.0), ANGLES)
    assert st.state == "looking" and not st.done  # first it turns round to look behind (270° scan)
    assert req.heading == pytest.approx(-math.pi) and req.vx == 0.0
    req, st = ex.step(1.0, (0.0, 0.0, 1.0), np.full(1081, 4.0), ANGLES)
    assert st.state == "looking" and req.heading == pytest.approx(-math.pi)
    req, st = ex.step(2.0, (0.0, 0.0, math.pi), np.full(1081, 4.0), ANGLES)
    assert req is None and st.done and not st.failed and "no opening" in st.reason


def test_explorer_revisits_end_done():
    ex = OpeningExplorer(OpeningParams(recent_targets=0, revisit_limit=3))
    scan = scan_of(ROOM + PARTITION)
    ok = [ex._select(float(t), (0.0, 0.0, 0.0), scan, ANGLES, 0.0, 30.0) for t in range(4)]
    assert ok == [True, True, True, False]
    assert ex.status().done and "nothing new" in ex.status().reason


def test_explorer_recent_targets_are_skipped():
    ex = OpeningExplorer(OpeningParams(recent_targets=3))
    two = ROOM + PARTITION + [((-6.0, 3.0), (1.0, 3.0))]  # a second corner at (1, 3), ahead-left
    scan = scan_of(two)
    ex._select(0.0, (0.0, 0.0, 0.0), scan, ANGLES, 0.0, 30.0)
    first = ex.target.target
    ex._select(1.0, (0.0, 0.0, 0.0), scan, ANGLES, 0.0, 30.0)
    assert math.dist(first, ex.target.target) > 1.5  # the other opening, not the same one again
    corners = [o.corner for o in detect_openings(scan, ANGLES, (0, 0, 0), ex.p)]
    assert len(corners) == 2 and min(math.dist(c, (1.0, 3.0)) for c in corners) < 0.05


def test_explorer_stuck_and_time_limit():
    ex = OpeningExplorer(OpeningParams(stuck_window=5.0))
    scan = scan_of(ROOM + PARTITION)
    for t in range(7):
        req, st = ex.step(float(t), (0.0, 0.0, 0.0), scan, ANGLES)
    assert req is None and st.failed and "stuck" in st.reason
    ex = OpeningExplorer(OpeningParams(time_limit=3.0))
    for t in range(5):
        req, st = ex.step(float(t), (float(t), 0.0, 0.0), scan, ANGLES)
    assert req is None and st.failed and "time limit" in st.reason


def test_progress_monitor():
    m = ProgressMonitor(window=2.0, distance=0.5)
    assert not m.update(0.0, 0.0, 0.0)
    assert not m.update(1.5, 0.2, 0.0)
    assert not m.update(2.5, 0.6, 0.0)  # moved away: anchor reset
    assert not m.update(4.0, 0.6, 0.1)
    assert m.update(4.6, 0.6, 0.1)
