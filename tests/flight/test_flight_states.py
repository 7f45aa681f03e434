"""Every transition of the flight state machine, driven by hand-made poses."""

import math

import numpy as np
import pytest

from quadscout.common import protocol as fi
from quadscout.common.protocol import Goal, MissionOrder, VelocityRequest
from quadscout.services.flight.controller import FlightController
from quadscout.services.flight.params import FlightParams

ANGLES = np.deg2rad(-135.0 + 0.25 * np.arange(1081))
SONAR_MIN, SONAR_MAX = 0.1524, 6.45
OPEN = np.full(1081, np.inf)


class Rig:
    """A controller with a pose that the test sets, and a clock."""

    def __init__(self, **kw):
        self.fc = FlightController(FlightParams(**kw))
        self.t = 0.0
        self.pose = [0.0, 0.0, 0.0, 0.0]
        self.vz = 0.0  # the pose's vertical speed (m/s)
        self.sonar: float | None = None  # the sonar's range (m) at every step; None: no reading
        self.seq = 0

    def cmd(self, kind, **kw):
        self.seq += 1
        self.fc.on_mission_command(MissionOrder(kind, self.seq, **kw))

    def step(self, dt=0.05, pose=True, scan=True):
        self.t += dt
        if pose:
            self.fc.on_pose(self.t, *self.pose, self.vz)
        if self.sonar is not None:
            self.fc.on_sonar(self.t, self.sonar, SONAR_MIN, SONAR_MAX)
        if scan:
            self.fc.on_scan(OPEN, ANGLES, stamp=self.t)
        return self.fc.step(self.t)

    def airborne(self):
        self.cmd("takeoff")
        self.step()
        self.pose[2] = 0.5
        _, _, st = self.step()
        assert st.state == fi.HOVERING
        return st


def test_ground_at_rest_until_takeoff():
    r = Rig()
    cmd, arm, st = r.step()
    assert (
        st.state == fi.GROUND_AT_REST and not arm and (cmd.vx, cmd.vy, cmd.vz, cmd.yaw_rate) == (0, 0, 0, 0)
    )
    r.cmd("land")  # landing on the ground: stays put, disarmed
    assert r.step()[2].state == fi.GROUND_AT_REST


def test_takeoff_ascends_then_hovers():
    r = Rig()
    r.cmd("takeoff")
    cmd, arm, st = r.step()
    assert st.state == fi.ASCENDING and arm and cmd.vz > 0.0
    r.pose[2] = 0.3
    assert r.step()[2].state == fi.ASCENDING
    r.pose[2] = 0.47  # within altitude_tolerance of 0.5
    cmd, arm, st = r.step()
    assert st.state == fi.HOVERING and arm


def test_destination_heading_flying_reached():
    r = Rig()
    r.airborne()
    r.cmd("navigate")
    r.fc.on_goal(Goal(((0.0, 3.0),), goal_id=7))  # due north, vehicle faces east
    cmd, _, st = r.step()
    assert st.state == fi.CORRECTING_HEADING and st.outcome == fi.DESTINATION_NOT_REACHED and st.goal_id == 7
    assert cmd.yaw_rate > 0.0 and abs(cmd.vx) < 0.05  # turns left on the spot
    r.pose[3] = math.pi / 2 - 0.02
    cmd, _, st = r.step()
    assert st.state == fi.FLYING_TO_DESTINATION
    cmd, _, st = r.step()
    assert cmd.vx > 0.3 and cmd.vy == 0.0  # thesis: v_y,d = 0
    r.pose[:2] = [0.05, 2.9]
    cmd, _, st = r.step()
    assert st.state == fi.HOVERING and st.outcome == fi.DESTINATION_REACHED and st.goal_id == 7


def test_flying_back_to_correcting_heading_on_large_error():
    r = Rig()
    r.airborne()
    r.cmd("goto", waypoints=((5.0, 0.0),))
    r.step()
    assert r.step()[2].state == fi.FLYING_TO_DESTINATION
    r.pose[3] = 1.0  # blown off heading by more than heading_recorrect
    assert r.step()[2].state == fi.CORRECTING_HEADING


def test_new_goal_while_flying_restarts_heading_correction():
    r = Rig()
    r.airborne()
    r.cmd("navigate")
    r.fc.on_goal(Goal(((5.0, 0.0),), goal_id=1))
    r.step()
    assert r.step()[2].state == fi.FLYING_TO_DESTINATION
    r.fc.on_goal(Goal(((0.0, -5.0),), goal_id=2))
    st = r.step()[2]
    assert st.state == fi.CORRECTING_HEADING and st.goal_id == 2 and st.outcome == fi.DESTINATION_NOT_REACHED
    r.fc.on_goal(Goal((), goal_id=3))  # empty goal: cancel
    assert r.fc.state == fi.HOVERING


def test_path_waypoints_are_passed_in_order():
    r = Rig()
    r.airborne()
    r.cmd("goto", waypoints=((2.0, 0.0), (2.0, 2.0)))
    r.step()
    st = r.step()[2]
    assert (
        st.state == fi.FLYING_TO_DESTINATION and st.waypoint_index == 0 and st.destination[:2] == (2.0, 0.0)
    )
    r.pose[:2] = [1.7, 0.0]  # within waypoint_tolerance of the first: next waypoint, 90 deg left
    st = r.step()[2]
    assert st.waypoint_index == 1 and st.state == fi.CORRECTING_HEADING


def test_nav_goals_and_velocities_ignored_in_mission_mode():
    r = Rig()
    r.airborne()
    r.fc.on_goal(Goal(((3.0, 0.0),), goal_id=1))
    r.fc.on_velocity(VelocityRequest(0.5, 0.0), r.t)
    assert r.step()[2].state == fi.HOVERING


def test_velocity_following_and_lapse():
    r = Rig()
    r.airborne()
    r.cmd("navigate")
    r.fc.on_velocity(VelocityRequest(0.4, 0.1, yaw_rate=0.2), r.t)
    cmd, _, st = r.step()
    assert st.state == fi.FOLLOWING_VELOCITY
    assert (cmd.vx, cmd.vy, cmd.yaw_rate) == pytest.approx((0.4, 0.1, 0.2))
    # World frame: vehicle facing north, request east -> body right (negative y).
    r.pose[3] = math.pi / 2
    r.fc.on_velocity(VelocityRequest(0.3, 0.0, frame="world"), r.t)
    cmd, _, _ = r.step()
    assert cmd.vx == pytest.approx(0.0, abs=1e-9) and cmd.vy == pytest.approx(-0.3)
    for _ in range(12):  # > velocity_timeout without a request
        cmd, _, st = r.step()
    assert st.state == fi.HOVERING
    # A mission command takes control back: requests ignored.
    r.cmd("hold")
    r.fc.on_velocity(VelocityRequest(0.4, 0.0), r.t)
    assert r.step()[2].state == fi.HOVERING


def test_velocity_request_heading_and_altitude():
    r = Rig()
    r.airborne()
    r.cmd("navigate")
    r.fc.on_velocity(VelocityRequest(0.0, 0.0, heading=1.0, altitude=1.0), r.t)
    cmd, _, _ = r.step()
    assert cmd.yaw_rate > 0.0 and cmd.vz > 0.0


def test_landing_and_landed_and_takeoff_again():
    r = Rig()
    r.airborne()
    r.cmd("land")
    cmd, arm, st = r.step()
    assert st.state == fi.LANDING and cmd.vz < 0.0 and arm
    # on its legs: the sonar at its minimum, no descent; touch-down after touchdown_time, not before
    r.pose[2], r.vz, r.sonar = 0.1, 0.0, SONAR_MIN
    t0 = r.t
    while True:
        cmd, arm, st = r.step(dt=0.02)
        if st.state == fi.LANDED:
            break
        assert arm and r.t - t0 < r.fc.p.touchdown_time + 0.1
    assert r.t - t0 >= r.fc.p.touchdown_time - 0.03 and not arm and "touched down" in st.reason
    cmd, arm, st = r.step()
    assert st.state == fi.LANDED and not arm and cmd.vz == 0.0
    r.cmd("takeoff")
    assert r.step()[2].state == fi.ASCENDING


def _landing_for(r: Rig, seconds: float) -> list:
    out = []
    t0 = r.t
    while r.t - t0 < seconds:
        out.append(r.step(dt=0.02))
    return out


def test_touch_down_needs_contact_never_the_estimate_alone():
    """The estimate says the vehicle is on the floor (z 0, not descending), but the sonar reads 1.3 m (issue 23:
    it 'landed' 1.4 m above the floor and cut its motors). No touch-down: it keeps descending, armed."""
    r = Rig()
    r.airborne()
    r.cmd("land")
    r.pose[2], r.vz, r.sonar = 0.0, 0.0, 1.3
    out = _landing_for(r, 10.0)
    assert all(st.state == fi.LANDING and arm and cmd.vz < 0 for cmd, arm, st in out)


@pytest.mark.parametrize(("vz", "sonar", "why"), [
    (-0.3, SONAR_MIN, "still descending onto a bench: the sonar at its minimum but the vehicle moving"),
    (0.0, None, "no sonar reading at all"),
])
def test_no_touch_down_without_both_kinds_of_evidence(vz, sonar, why):
    r = Rig()
    r.airborne()
    r.cmd("land")
    r.pose[2], r.vz, r.sonar = 0.1, vz, sonar
    out = _landing_for(r, 5.0)
    assert all(st.state == fi.LANDING and arm for _, arm, st in out), why


def test_a_stale_sonar_is_no_evidence():
    r = Rig()
    r.airborne()
    r.cmd("land")
    r.pose[2], r.vz, r.sonar = 0.1, 0.0, SONAR_MIN
    r.step(dt=0.02)
    r.sonar = None  # the last reading ages: after sonar_timeout it is no evidence
    out = _landing_for(r, 3.0)
    assert all(st.state == fi.LANDING and arm for _, arm, st in out)


def test_on_the_ground_unexpectedly_is_landed_and_disarmed():
    """Airborne (the sonar measured a range), then lying on the floor while a climb is commanded (its motors
    failed): after crash_time it is Landed and disarmed, and says why."""
    r = Rig()
    r.sonar = 0.55
    r.airborne()
    r.step()
    r.pose[2], r.vz, r.sonar = 0.1, 0.0, SONAR_MIN  # on the floor, the altitude setpoint 0.5 m above
    out = _landing_for(r, r.fc.p.touchdown_time + r.fc.p.crash_time + 0.2)
    states = [st.state for _, _, st in out]
    assert states[0] == fi.HOVERING and states[-1] == fi.LANDED and not out[-1][1]
    assert "on the ground unexpectedly" in out[-1][2].reason


def test_hovering_over_a_bench_is_not_a_landing():
    """At its altitude over a 0.45 m bench the sonar reads its minimum and the vehicle is still: nothing is
    commanded that it does not do, so it is neither landed nor on the ground unexpectedly."""
    r = Rig()
    r.sonar = 0.55
    r.airborne()
    r.sonar = SONAR_MIN
    out = _landing_for(r, 5.0)
    assert all(st.state == fi.HOVERING and arm for _, arm, st in out)


def test_taking_off_is_not_on_the_ground_unexpectedly():
    """Before the sonar has measured a range since the take-off, contact while climbing is the take-off itself."""
    r = Rig()
    r.sonar = SONAR_MIN
    r.cmd("takeoff")
    out = _landing_for(r, 3.0)
    assert all(st.state == fi.ASCENDING and arm for _, arm, st in out)


def test_repeated_mission_command_is_ignored():
    r = Rig()
    r.fc.on_mission_command(MissionOrder("takeoff", 5))
    r.step()
    r.pose[2] = 0.5
    r.step()
    r.fc.on_mission_command(MissionOrder("land", 5))  # same seq: a repeat
    assert r.step()[2].state == fi.HOVERING
    with pytest.raises(ValueError):
        r.fc.on_mission_command(MissionOrder("jump", 9))


def test_stale_pose_hovers_then_recovers():
    r = Rig()
    r.airborne()
    r.cmd("goto", waypoints=((5.0, 0.0),))
    r.step()
    cmd, _, st = r.step()
    assert cmd.vx > 0.2
    for _ in range(4):  # 0.2 s without pose: still fresh (pose_timeout 0.3 s)
        cmd, _, st = r.step(pose=False)
    assert not st.pose_stale
    for _ in range(4):
        cmd, arm, st = r.step(pose=False)
    assert st.pose_stale and arm and (cmd.vx, cmd.vy, cmd.vz, cmd.yaw_rate) == (0.0, 0.0, 0.0, 0.0)
    cmd, _, st = r.step()
    assert not st.pose_stale and cmd.vx > 0.0


def test_speed_limited_by_obstacle_and_blind():
    r = Rig()
    r.airborne()
    r.cmd("goto", waypoints=((10.0, 0.0),))
    r.step()
    r.step()
    wall = np.where(np.cos(ANGLES) > 1e-6, 1.0 / np.maximum(np.cos(ANGLES), 1e-6), np.inf)  # wall 1 m ahead
    r.fc.on_scan(wall, ANGLES, stamp=r.t + 0.05)
    r.t += 0.05
    r.fc.on_pose(r.t, *r.pose)
    cmd, _, st = r.fc.step(r.t)
    p = r.fc.p
    d = 1.0 - p.vehicle_radius - p.safety_margin
    assert cmd.vx <= math.sqrt(2 * p.max_deceleration * d) + 1e-9
    assert cmd.vx * p.reaction_time + cmd.vx**2 / (2 * p.max_deceleration) <= d + 1e-9
    # No scan for longer than scan_timeout: blind limit (0 by default).
    for _ in range(12):
        cmd, _, st = r.step(scan=False)
    assert cmd.vx == 0.0 and st.speed_limit == 0.0


def test_repeated_goal_is_not_restarted_and_replanned_path_flies_on():
    r = Rig()
    r.airborne()
    r.cmd("navigate")
    r.fc.on_goal(Goal(((5.0, 0.0),), goal_id=4))
    r.step()
    assert r.step()[2].state == fi.FLYING_TO_DESTINATION
    r.fc.on_goal(Goal(((5.0, 0.0),), goal_id=4))  # republished: no restart
    assert r.step()[2].state == fi.FLYING_TO_DESTINATION
    r.fc.on_goal(Goal(((2.0, 0.1), (5.0, 0.0)), goal_id=4))  # replanned path, same goal
    st = r.step()[2]
    assert st.state == fi.FLYING_TO_DESTINATION and st.waypoint_count == 2
    r.pose[:2] = [4.9, 0.0]
    r.fc.on_goal(Goal(((5.0, 0.0),), goal_id=4))
    st = r.step()[2]
    assert st.state == fi.HOVERING and st.outcome == fi.DESTINATION_REACHED
    r.fc.on_goal(Goal(((5.0, 0.0),), goal_id=4))  # republished after reaching it: stays reached
    st = r.step()[2]
    assert st.state == fi.HOVERING and st.outcome == fi.DESTINATION_REACHED
    r.fc.on_goal(Goal(((5.0, 0.0),), goal_id=5))  # a new goal id, even to the same place: a new goal
    assert r.fc.outcome == fi.DESTINATION_NOT_REACHED


def test_a_sonar_too_near_to_measure_raises_the_altitude_until_past_the_surface():
    """Hovering at the operating altitude (0.5 m) over a counter 0.4 m high: the sonar reads its minimum (the
    counter is nearer than it can measure). The altitude setpoint rises to keep surface_clearance (0.3 m) of
    range and the vehicle climbs; over the counter at that clearance it holds it (no descent back into the
    blind zone); past the counter (the floor again) it returns to its altitude. A desk that the sonar still
    measures (0.2 m) changes nothing, and landing it keeps descending."""
    r = Rig()
    r.airborne()
    r.sonar = 0.45  # the floor: nothing near
    cmd, _, _ = r.step()
    assert abs(cmd.vz) < 0.05
    r.sonar = 0.2  # a desk in range: no climb
    cmd, _, _ = r.step()
    assert abs(cmd.vz) < 0.05
    r.sonar = SONAR_MIN
    cmd, arm, st = r.step()
    assert arm and st.state == fi.HOVERING
    assert cmd.vz >= 0.8 * FlightParams().vertical.kp * (0.3 - SONAR_MIN), cmd.vz
    r.pose[2], r.sonar = 0.6, 0.25  # climbed 0.1 m, still short of the clearance: climbs on
    for _ in range(5):
        cmd, _, _ = r.step()
    assert cmd.vz > 0.02
    r.pose[2], r.sonar = 0.65, 0.3  # at the clearance over the counter: holds, does not sink back
    for _ in range(5):
        cmd, _, _ = r.step()
    assert abs(cmd.vz) < 0.05
    r.sonar = 0.6  # past the counter: back down to 0.5 m
    for _ in range(5):
        cmd, _, _ = r.step()
    assert cmd.vz < -0.05
    r.cmd("land")
    r.sonar = SONAR_MIN
    cmd, arm, st = r.step()
    assert st.state == fi.LANDING and cmd.vz < 0


def test_no_surface_clearance_when_it_is_zero():
    r = Rig(surface_clearance=0.0)
    r.airborne()
    r.sonar = 0.45
    r.step()
    r.sonar = SONAR_MIN
    cmd, _, _ = r.step()
    assert abs(cmd.vz) < 0.05
