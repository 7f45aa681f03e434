"""Wall following on hand-made scans: Table 3.1's rows, eq. 3.44, the 90° turn, lap completion, ending."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_navigation_wall_world import ANGLES, scan_of  # noqa: E402

from quadscout.services.navigation.params import WallParams  # noqa: E402
from quadscout.services.navigation.wall import (  # noqa: E402
    GO_STRAIGHT,
    TURN_CCW,
    TURN_CW,
    WallFollower,
    decide,
    left_wall_distance,
    wall_ranges,
)

LEFT_WALL = [((-20.0, 1.0), (20.0, 1.0))]  # a wall 1 m to the left, parallel
FRONT_WALL = [((1.2, -20.0), (1.2, 20.0))]  # a wall 1.2 m ahead (below 1.5 m)


def test_decision_table_rows():
    assert decide(False, False) == TURN_CCW  # 0 X (nothing ahead)
    assert decide(True, False) == GO_STRAIGHT  # 1 0
    assert decide(True, True) == TURN_CW  # 1 1
    assert decide(False, True) == TURN_CW  # 0 X with a wall ahead: Algorithm 1's right turn wins


def test_ranges_and_wall_distance():
    p = WallParams()
    r1, r2, r3 = wall_ranges(scan_of(LEFT_WALL), ANGLES, p)
    assert r1 == pytest.approx(1 / math.cos(math.radians(10)), rel=1e-2)
    assert r2 == pytest.approx(r1, rel=1e-3)
    assert math.isinf(r3) or r3 == 30.0
    assert left_wall_distance(r1, r2, math.radians(10)) == pytest.approx(1.0, rel=1e-2)


def row(walls, pose=(0.0, 0.0, 0.0)):
    wf = WallFollower()
    wf.state = "following"  # past the seek phase
    wf._t0 = 0.0
    req, st = wf.step(1.0, pose, scan_of(walls, pose), ANGLES)
    return wf, req, st


def test_row_no_left_wall_turns_ccw():
    wf, req, _ = row([])
    assert wf.action == TURN_CCW and req.yaw_rate > 0.0 and req.vx > 0.0


def test_row_left_wall_no_front_goes_straight_eq_3_44():
    p = WallParams()
    wf, req, _ = row(LEFT_WALL)
    assert wf.action == GO_STRAIGHT
    assert req.vx == pytest.approx(p.forward_speed, abs=0.05) and req.yaw_rate == pytest.approx(0.0, abs=0.02)
    # Converging wall (vehicle yawed 10° towards it): Range2 < Range1, turns clockwise by eq. 3.44.
    wf, req, _ = row(LEFT_WALL, pose=(0.0, 0.0, math.radians(10)))
    r1, r2, _ = wall_ranges(scan_of(LEFT_WALL, (0.0, 0.0, math.radians(10))), ANGLES, p)
    assert r2 < r1 and req.yaw_rate == pytest.approx(max(-p.turn_rate, p.k_yaw * (r2 - r1)), abs=1e-9)
    assert req.yaw_rate < 0.0
    # Diverging wall: counter-clockwise.
    wf, req, _ = row(LEFT_WALL, pose=(0.0, 0.0, math.radians(-10)))
    assert req.yaw_rate > 0.0


def test_row_wall_distance_keeping():
    wf, req, _ = row([((-20.0, 1.6), (20.0, 1.6))])  # too far: drift left
    assert req.vy > 0.0
    wf, req, _ = row([((-20.0, 0.7), (20.0, 0.7))])  # too near: drift right
    assert req.vy < 0.0


def test_row_left_and_front_turns_90_right_then_follows():
    wf, req, st = row(LEFT_WALL + FRONT_WALL)
    assert wf.action == TURN_CW and st.state == "turning"
    assert req.heading == pytest.approx(-math.pi / 2) and abs(req.vx) < 0.1
    # Still turning at 45°:
    req, st = wf.step(
        2.0, (0.0, 0.0, -math.pi / 4), scan_of(LEFT_WALL + FRONT_WALL, (0, 0, -math.pi / 4)), ANGLES
    )
    assert st.state == "turning" and req.heading == pytest.approx(-math.pi / 2)
    # Turned: the front wall is now on the left, nothing ahead: follow it.
    pose = (0.0, 0.0, -math.pi / 2 + 0.01)
    req, st = wf.step(3.0, pose, scan_of(LEFT_WALL + FRONT_WALL, pose), ANGLES)
    assert st.state == "following" and wf.action == GO_STRAIGHT


def test_seeking_flies_straight_until_a_wall():
    wf = WallFollower()
    req, st = wf.step(0.0, (0.0, 0.0, 0.0), scan_of([]), ANGLES)
    assert st.state == "seeking" and req.vx > 0.0 and req.yaw_rate == 0.0
    req, st = wf.step(1.0, (0.5, 0.0, 0.0), scan_of(FRONT_WALL, (0.5, 0.0, 0.0)), ANGLES)
    assert st.state == "turning"


def walk_square(wf, corners, steps=40):
    """Feed odometry along a closed polygon, facing along each side; returns the first (leg, s) where done."""
    done_at = None
    for k in range(len(corners) - 1):
        (ax, ay), (bx, by) = corners[k], corners[k + 1]
        yaw = math.atan2(by - ay, bx - ax)
        for s in np.linspace(0, 1, steps + 1)[1:]:
            x, y = ax + s * (bx - ax), ay + s * (by - ay)
            wf._odometry(x, y, yaw)
            if done_at is None and wf.lap_complete(x, y, yaw):
                done_at = (k, s)
    return done_at


def test_lap_completion_rule():
    wf = WallFollower(WallParams(lap_min_distance=8.0, lap_radius=1.0, lap_min_heading_change=300.0))
    wf._odometry(0.0, 0.0, 0.0)
    # A 4 m x 4 m square clockwise (as a left-wall follower goes round a room).
    done_at = walk_square(wf, [(0, 0), (4, 0), (4, -4), (0, -4), (0, 0)])
    assert wf.heading_change == pytest.approx(-math.radians(270))  # 3 turns seen from the first leg's heading
    assert done_at is None  # 270° net turn: not yet a lap
    wf._odometry(0.0, 0.0, 0.0)  # the fourth turn, back on the start heading
    assert wf.lap_complete(0.0, 0.0, 0.0)
    assert wf.lap_complete(3.0, 0.0, 0.0)  # anywhere back on its own trail, facing the same way
    assert not wf.lap_complete(3.0, 0.0, math.pi)  # on the trail but the other way round
    assert not wf.lap_complete(2.0, -2.0, 0.0)  # off the trail


def test_counter_clockwise_lap_is_an_island_not_the_room():
    wf = WallFollower()
    wf._odometry(0.0, 0.0, 0.0)
    walk_square(wf, [(0, 0), (4, 0), (4, 4), (0, 4), (0, 0)])
    wf._odometry(0.0, 0.0, 0.0)
    hit = wf.lap_closed(0.0, 0.0, 0.0)
    assert hit is not None and hit[1] == pytest.approx(2 * math.pi)
    assert not wf.lap_complete(0.0, 0.0, 0.0)


def test_near_start_early_is_not_a_lap():
    wf = WallFollower()
    wf._odometry(0.0, 0.0, 0.0)
    wf._odometry(0.5, 0.0, 0.0)
    assert not wf.lap_complete(0.5, 0.0, 0.0)


def test_open_space_arc_returns_to_seeking():
    wf = WallFollower()
    wf.state, wf._t0 = "following", 0.0
    yaw = 0.0
    for k in range(200):
        yaw = math.remainder(yaw + 0.05, 2 * math.pi)
        pose = (math.cos(yaw), math.sin(yaw), yaw)
        req, st = wf.step(0.1 * k, pose, scan_of([], pose), ANGLES)
        if st.state == "seeking":
            break
    assert st.state == "seeking" and 0.05 * k > 2 * math.pi  # after a full circle, not before


def test_time_limit_and_stuck_end_with_reason():
    wf = WallFollower(WallParams(time_limit=10.0))
    scan = scan_of(LEFT_WALL)
    wf.step(0.0, (0.0, 0.0, 0.0), scan, ANGLES)
    req, st = wf.step(11.0, (20.0, 0.0, 0.0), scan, ANGLES)
    assert req is None and st.done and st.failed and "time limit" in st.reason
    wf = WallFollower(WallParams(stuck_window=5.0))
    for t in range(8):
        req, st = wf.step(float(t), (0.0, 0.0, 0.0), scan, ANGLES)
    assert req is None and st.done and st.failed and "stuck" in st.reason
    assert wf.step(9.0, (0.0, 0.0, 0.0), scan, ANGLES)[0] is None  # stays ended
