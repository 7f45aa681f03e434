"""A restarted flight controller takes the vehicle over (issue 18): airborne stays airborne, the path in hand is
flown on, and a mission command seq far ahead is rejected rather than adopted."""

import math

import numpy as np
import pytest
from pointmass import SONAR_MAX, SONAR_MIN, PointMass, sonar_range

from quadscout.common import protocol as fi
from quadscout.common.protocol import Goal, MissionOrder
from quadscout.services.flight.controller import FlightController, Resume
from quadscout.services.flight.params import FlightParams

ANGLES = np.deg2rad(-135.0 + 0.25 * np.arange(1081))
OPEN = np.full(1081, np.inf)
PATH = ((2.0, 0.0), (4.0, 0.0), (4.0, 3.0))


def fly(fc: FlightController, pm: PointMass, t: float, until: float, dt: float = 0.02, check=None) -> float:
    while t < until - 1e-9:
        t = round(t + dt, 9)
        fc.on_pose(t, *pm.pos, pm.yaw, vz=float(pm.vel[2]))
        fc.on_scan(OPEN, ANGLES, stamp=t)
        fc.on_sonar(t, sonar_range(float(pm.pos[2])), SONAR_MIN, SONAR_MAX)  # touch-down needs contact
        cmd, armed, st = fc.step(t)
        if check is not None:
            check(armed, st)
        pm.step(cmd, armed, dt)
    return t


def test_a_restart_in_the_air_never_disarms_and_holds_where_it_is() -> None:
    pm = PointMass(x=1.0, y=2.0, z=0.6, yaw=0.3)
    pm.vel[:] = (0.4, 0.0, 0.0)  # still moving when the new controller takes over
    fc = FlightController(FlightParams(), 0.6)
    fc.resume(Resume(fi.HOVERING, fi.MODE_NAVIGATION, 7, armed=True))
    seen = []
    fly(fc, pm, 50.0, 54.0, check=lambda armed, st: seen.append((armed, st.state)))
    assert all(armed for armed, _ in seen) and {s for _, s in seen} == {fi.HOVERING}
    assert abs(pm.pos[2] - 0.6) < 0.05 and math.hypot(pm.pos[0] - 1.0, pm.pos[1] - 2.0) < 0.3
    assert fc.mode == fi.MODE_NAVIGATION and fc._mission_seq == 7


def test_a_restart_mid_goal_flies_the_same_goal_on_from_where_the_vehicle_is() -> None:
    pm = PointMass(x=3.0, y=0.1, z=0.6, yaw=0.0)  # between the first and the second waypoint
    fc = FlightController(FlightParams(), 0.6)
    fc.resume(Resume(fi.FLYING_TO_DESTINATION, fi.MODE_NAVIGATION, 3, True, goal_id=12,
                     outcome=fi.DESTINATION_NOT_REACHED, path=PATH, altitude=0.6))
    xs = []
    t = fly(fc, pm, 10.0, 10.1, check=lambda armed, st: xs.append(st.waypoint_index))
    assert xs[-1] == 1  # not back to (2, 0): on to the second waypoint
    fc.on_goal(Goal(PATH, 12, 0.6))  # navigation's repeat of the goal in hand: nothing new
    t = fly(fc, pm, t, t + 25.0)
    _, _, st = fc.step(t)
    assert st.outcome == fi.DESTINATION_REACHED and st.goal_id == 12
    assert math.hypot(pm.pos[0] - 4.0, pm.pos[1] - 3.0) < 0.3
    assert min(x for x in xs) >= 1


def test_a_restart_on_the_way_home_lands_at_home_after_the_goto() -> None:
    pm = PointMass(x=4.0, y=1.0, z=0.6, yaw=math.pi)
    fc = FlightController(FlightParams(), 0.6)
    home_path = ((4.0, 0.0), (0.0, 0.0))
    fc.resume(Resume(fi.FLYING_TO_DESTINATION, fi.MODE_MISSION, 9, True, path=home_path))
    t = fly(fc, pm, 0.0, 25.0)
    assert fc.outcome == fi.DESTINATION_REACHED and math.hypot(*pm.pos[:2]) < 0.3
    assert fc.on_mission_command(MissionOrder("goto", 9, waypoints=home_path)) == "repeat"
    assert fc.on_mission_command(MissionOrder("land", 10)) == "taken"
    fly(fc, pm, t, t + 10.0)
    assert fc.state == fi.LANDED and not fc.armed


@pytest.mark.parametrize(("state", "armed", "expect_state", "expect_armed"), [
    (fi.LANDING, True, fi.LANDING, True),
    (fi.ASCENDING, True, fi.ASCENDING, True),
    (fi.GROUND_AT_REST, False, fi.GROUND_AT_REST, False),
    (fi.LANDED, False, fi.LANDED, False),
    (fi.HOVERING, False, fi.GROUND_AT_REST, False),  # disarmed in the earlier run: not airborne
])
def test_every_state_is_taken_over_as_it_was(state, armed, expect_state, expect_armed) -> None:
    fc = FlightController(FlightParams(), 0.6)
    fc.resume(Resume(state, fi.MODE_MISSION, 4, armed))
    assert (fc.state, fc.armed) == (expect_state, expect_armed)
    fc.on_pose(1.0, 0.0, 0.0, 0.4 if expect_armed else 0.0, 0.0)
    _, armed_now, st = fc.step(1.0)
    assert armed_now == expect_armed


def test_a_command_seq_far_ahead_is_rejected_not_adopted() -> None:
    fc = FlightController(FlightParams(mission_seq_window=100), 0.6)
    assert fc.on_mission_command(MissionOrder("land", 10**9)) == "rejected"  # not as the first either
    assert fc.on_mission_command(MissionOrder("takeoff", 1)) == "taken"
    assert fc.on_mission_command(MissionOrder("takeoff", 1)) == "repeat"
    assert fc.on_mission_command(MissionOrder("land", 10**9)) == "rejected"
    assert fc._mission_seq == 1  # the genuine commands that follow are still new
    assert fc.on_mission_command(MissionOrder("navigate", 2)) == "taken"
    assert fc.on_mission_command(MissionOrder("hold", 102)) == "taken"  # within the window
    assert fc.on_mission_command(MissionOrder("land", 203)) == "rejected"
