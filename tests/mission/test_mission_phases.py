"""Mission phases on hand-made flight/nav statuses, and one closed loop with the real flight controller."""

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1] / "flight"))
from pointmass import SONAR_MAX, SONAR_MIN, PointMass, sonar_range  # noqa: E402

from quadscout.common import protocol as fi  # noqa: E402
from quadscout.common.protocol import ControllerStatus  # noqa: E402
from quadscout.services.flight.controller import FlightController  # noqa: E402
from quadscout.services.mission.mission import (  # noqa: E402
    EXPLORING,
    IDLE,
    LANDED,
    LANDING,
    RETURNING,
    TAKING_OFF,
    Mission,
)
from quadscout.services.mission.params import MissionParams  # noqa: E402


def fs(stamp, state=fi.GROUND_AT_REST, pos=(1.0, 2.0, 0.0), seq=-1, outcome=fi.DESTINATION_NOT_REACHED):
    return ControllerStatus(
        stamp=stamp,
        state=state,
        mode=fi.MODE_MISSION,
        armed=False,
        outcome=outcome,
        goal_id=None,
        destination=None,
        waypoint_index=0,
        waypoint_count=0,
        position=pos,
        yaw=0.0,
        pose_stale=False,
        speed_limit=math.inf,
        mission_seq=seq,
    )


def test_full_sequence_of_phases():
    m = Mission()
    cmd, st = m.step(0.0, None, None)
    assert st.phase == IDLE and cmd is None and st.flight_lost
    cmd, st = m.step(0.1, None, fs(0.1))
    assert st.phase == TAKING_OFF and cmd.kind == "takeoff" and st.home == (1.0, 2.0)
    cmd, st = m.step(0.2, None, fs(0.2, fi.ASCENDING, seq=cmd.seq))
    assert st.phase == TAKING_OFF and cmd is None  # not repeated before resend_period
    cmd, st = m.step(1.3, None, fs(1.3, fi.ASCENDING, seq=1))
    assert cmd is not None and cmd.kind == "takeoff" and cmd.seq == 1  # repeated, same seq
    cmd, st = m.step(1.4, None, fs(1.4, fi.HOVERING, seq=1))
    assert st.phase == EXPLORING and cmd.kind == "navigate"
    cmd, st = m.step(2.0, {"done": False}, fs(2.0, fi.FLYING_TO_DESTINATION, pos=(5.0, 5.0, 0.5), seq=2))
    assert st.phase == EXPLORING and st.reason == ""
    cmd, st = m.step(3.0, {"done": True, "reason": "no point left"}, fs(3.0, fi.HOVERING, (5, 5, 0.5), seq=2))
    assert st.phase == RETURNING and cmd.kind == "goto" and cmd.waypoints == ((1.0, 2.0),)
    assert "navigation done: no point left" in st.reason
    # The old nav outcome (DestinationReached before the goto was accepted) must not count.
    cmd, st = m.step(3.1, None, fs(3.1, fi.HOVERING, (5, 5, 0.5), seq=2, outcome=fi.DESTINATION_REACHED))
    assert st.phase == RETURNING
    cmd, st = m.step(9.0, None, fs(9.0, fi.HOVERING, (1, 2, 0.5), seq=3, outcome=fi.DESTINATION_REACHED))
    assert st.phase == LANDING and cmd.kind == "land"
    cmd, st = m.step(9.5, None, fs(9.5, fi.LANDING, (1, 2, 0.2), seq=4))
    assert st.phase == LANDING
    cmd, st = m.step(10.0, None, fs(10.0, fi.LANDED, (1, 2, 0.0), seq=4))
    assert st.phase == LANDED and st.finished and st.success and cmd is None


def to_exploring(m, t=1.0):
    m.step(0.0, None, fs(0.0))
    m.step(t, None, fs(t, fi.HOVERING, seq=1))
    assert m.phase == EXPLORING


def test_time_limit_returns_and_lands():
    m = Mission(MissionParams(time_limit=100.0))
    to_exploring(m)
    cmd, st = m.step(99.0, {"done": False}, fs(99.0, fi.FLYING_TO_DESTINATION, (8, 8, 0.5), seq=2))
    assert st.phase == EXPLORING
    cmd, st = m.step(100.5, {"done": False}, fs(100.5, fi.FLYING_TO_DESTINATION, (8, 8, 0.5), seq=2))
    assert st.phase == RETURNING and cmd.kind == "goto" and "time limit" in st.reason


def test_return_path_from_navigation_is_used():
    m = Mission()
    to_exploring(m)
    nav = {"state": "done", "reason": "all visited", "return_path": [(4.0, 4.0), (2.0, 2.0)]}
    cmd, st = m.step(5.0, nav, fs(5.0, fi.HOVERING, (6, 6, 0.5), seq=2))
    assert cmd.waypoints == ((4.0, 4.0), (2.0, 2.0), (1.0, 2.0))  # ends at home


def test_navigation_failed_reason():
    m = Mission()
    to_exploring(m)
    cmd, st = m.step(5.0, {"done": True, "failed": True, "reason": "stuck"}, fs(5.0, fi.HOVERING, seq=2))
    assert st.phase == RETURNING and st.reason == "navigation failed: stuck"


def test_return_blocked_and_timeout_land():
    m = Mission(MissionParams(return_stuck_time=10.0, return_timeout=1000.0))
    to_exploring(m)
    m.step(2.0, {"done": True}, fs(2.0, fi.HOVERING, (6, 6, 0.5), seq=2))
    for t in range(3, 16):
        cmd, st = m.step(float(t), None, fs(float(t), fi.FLYING_TO_DESTINATION, (5.9, 6, 0.5), seq=3))
    assert st.phase == LANDING and "return blocked" in st.reason
    m.step(20.0, None, fs(20.0, fi.LANDED, (5.9, 6, 0.0), seq=4))
    assert m.phase == LANDED and not m.step(20.1, None, fs(20.1, fi.LANDED, seq=4))[1].success
    m = Mission(MissionParams(return_timeout=5.0))
    to_exploring(m)
    m.step(2.0, {"done": True}, fs(2.0, fi.HOVERING, (6, 6, 0.5), seq=2))
    for t in range(3, 9):
        cmd, st = m.step(float(t), None, fs(float(t), fi.FLYING_TO_DESTINATION, (6 - t / 2, 6, 0.5), seq=3))
    assert st.phase == LANDING and "return timeout" in st.reason


def test_a_stalled_return_never_lands_while_navigation_knows_a_path_home():
    """Issue 17: 'no progress' means no path. With a path home it re-plans every return_replan_time and flies
    on until return_timeout; without one it lands after return_stuck_time."""
    m = Mission(MissionParams(return_stuck_time=10.0, return_replan_time=3.0, return_timeout=40.0))
    to_exploring(m)
    nav = {"state": "done", "reason": "all visited", "return_path": [(4.0, 4.0), (2.0, 2.0)]}
    m.step(2.0, nav, fs(2.0, fi.HOVERING, (6, 6, 0.5), seq=2))
    seqs = set()
    for t in range(3, 40):
        cmd, st = m.step(float(t), nav, fs(float(t), fi.FLYING_TO_DESTINATION, (5.9, 6, 0.5), seq=3))
        seqs.add(cmd.seq if cmd is not None else None)
        assert st.phase == RETURNING, (t, st.reason)
    assert len(seqs - {None}) >= 5  # re-planned, again and again
    cmd, st = m.step(43.0, nav, fs(43.0, fi.FLYING_TO_DESTINATION, (5.9, 6, 0.5), seq=3))
    assert st.phase == LANDING and "return timeout" in st.reason


def test_takeoff_timeout_lands():
    m = Mission(MissionParams(takeoff_timeout=5.0))
    m.step(0.0, None, fs(0.0))
    cmd, st = m.step(6.0, None, fs(6.0, fi.ASCENDING, seq=1))
    assert st.phase == LANDING and cmd.kind == "land" and "takeoff timeout" in st.reason


def test_flight_down_while_exploring_ends():
    m = Mission()
    to_exploring(m)
    cmd, st = m.step(3.0, None, fs(3.0, fi.LANDED, seq=2))
    assert st.phase == LANDED and "unexpectedly" in st.reason


def test_closed_loop_with_flight_controller():
    """Mission + FlightController + point mass: a fake navigation that sends one goal and is done."""
    fc = FlightController()
    fc.p = replace(fc.p, blind_speed_limit=2.0)  # no LIDAR in this test
    m = Mission(MissionParams(time_limit=30.0))
    veh = PointMass(x=1.0, y=-1.0)
    dt, t = 0.02, 0.0
    nav = {"done": False}
    sent = False
    st = None
    phases = []
    while t < 60.0:
        fc.on_pose(t, *veh.pos, veh.yaw, float(veh.vel[2]))
        fc.on_sonar(t, sonar_range(float(veh.pos[2])), SONAR_MIN, SONAR_MAX)
        cmd, arm, fstat = fc.step(t)
        if fstat.mode == fi.MODE_NAVIGATION and not sent:
            fc.on_goal(fi.Goal(((4.0, 2.0),), goal_id=1))
            sent = True
        if sent and fstat.goal_id == 1 and fstat.outcome == fi.DESTINATION_REACHED:
            nav = {"done": True, "reason": "no point left"}
        mcmd, st = m.step(t, nav, fstat)
        if mcmd is not None:
            fc.on_mission_command(mcmd)
        if not phases or phases[-1] != st.phase:
            phases.append(st.phase)
        if st.finished:
            break
        veh.step(cmd, arm, dt)
        t += dt
    assert phases == [TAKING_OFF, EXPLORING, RETURNING, LANDING, LANDED]  # a pose at once: no Idle step
    assert np.hypot(veh.pos[0] - 1.0, veh.pos[1] + 1.0) < fc.p.position_tolerance + 0.05
    assert veh.pos[2] < 0.1 and st.reason == "navigation done: no point left"


def test_minimal_flight_status_dict_without_position_or_seq():
    """A decoded flight/status with only the message's v1 fields (state, outcome, ...): still flies."""
    m = Mission()

    def d(t, state, outcome=fi.DESTINATION_NOT_REACHED):
        return {"stamp": t, "state": state, "outcome": outcome, "goal_id": 0, "armed": True}

    cmd, st = m.step(0.0, None, d(0.0, fi.GROUND_AT_REST))
    assert st.phase == TAKING_OFF and st.home is None
    cmd, st = m.step(1.0, None, d(1.0, fi.HOVERING))
    assert st.phase == EXPLORING
    cmd, st = m.step(2.0, {"state": "done", "reason": "all visited"}, d(2.0, fi.HOVERING))
    assert st.phase == LANDING and "no home position" in st.reason  # no home, no return path: land here
    cmd, st = m.step(3.0, None, d(3.0, fi.LANDED))
    assert st.phase == LANDED and not st.success


def test_path_remaining_measures_along_the_path():
    from quadscout.services.mission.mission import path_remaining

    path = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))
    assert path_remaining(path, (0.0, 0.0))[0] == 30.0
    left, i = path_remaining(path, (5.0, 1.0))
    assert left == 1.0 + 5.0 + 20.0 and i == 0
    left, i = path_remaining(path, (10.0, 4.0), i)
    assert left == 16.0 and i == 1
    # the path's end passes close to its start: the vehicle cannot skip ahead beyond the window
    assert path_remaining(path, (0.5, 0.2), 0, window=1)[0] > 29.0
    assert path_remaining(((3.0, 4.0),), (0.0, 0.0)) == (5.0, 0)


def test_progress_home_is_along_the_path_that_leads_away_first():
    # home (1, 2); the vehicle at (6, 2) behind a wall: the way home goes 10 m north, west and back south
    m = Mission(MissionParams(return_stuck_time=10.0, return_replan_time=5.0))
    to_exploring(m)
    nav = {"done": True, "reason": "all seen", "return_path": [(6.0, 12.0), (1.0, 12.0), (1.0, 2.0)]}
    cmd, st = m.step(2.0, nav, fs(2.0, fi.HOVERING, (6, 2, 0.5), seq=2))
    assert st.phase == RETURNING and cmd.kind == "goto"
    seq = cmd.seq
    # 0.4 m/s north along the first leg: ever farther from home as the crow flies, yet progress
    for t in range(3, 28):
        cmd, st = m.step(float(t), nav, fs(float(t), fi.FLYING_TO_DESTINATION, (6, 2 + 0.4 * (t - 2), 0.5),
                                             seq=seq))
        assert st.phase == RETURNING, st.reason
        assert cmd is None or cmd.seq == seq  # no re-plan while it moves along the path


def test_a_blocked_return_flies_the_newest_path_and_lands_only_without_one():
    m = Mission(MissionParams(return_stuck_time=30.0, return_replan_time=5.0))
    to_exploring(m)
    nav = {"done": True, "return_path": [(6.0, 12.0), (1.0, 12.0), (1.0, 2.0)]}
    cmd, st = m.step(2.0, nav, fs(2.0, fi.HOVERING, (6, 2, 0.5), seq=2))
    first = cmd.seq
    newer = {"done": True, "return_path": [(8.0, 2.0), (8.0, -3.0), (1.0, -3.0), (1.0, 2.0)]}
    seqs = []
    for t in range(3, 12):  # held where it is (say, an obstacle seen late): no progress
        cmd, st = m.step(float(t), newer, fs(float(t), fi.HOVERING, (6, 2.1, 0.5), seq=first))
        if cmd is not None and cmd.seq != first and cmd.seq not in seqs:
            seqs.append(cmd.seq)
            assert cmd.kind == "goto" and cmd.waypoints == ((8.0, 2.0), (8.0, -3.0), (1.0, -3.0), (1.0, 2.0))
    assert st.phase == RETURNING and len(seqs) == 1
    # then the navigation finds no path at all: it lands after return_stuck_time, saying where and why
    for t in range(12, 40):
        cmd, st = m.step(float(t), {"done": True, "return_path": []}, fs(float(t), fi.HOVERING, (6, 2.1, 0.5),
                                                                            seq=seqs[0]))
    assert st.phase == LANDING and "no path home in the known map" in st.reason
    assert "at (6.0, 2.1)" in st.reason and "m from home" in st.reason
