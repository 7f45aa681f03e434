"""A restarted mission goes on from its last mission/status and mission/command (issue 18): the phase, home and
the mission clock come back; it never takes off again from Idle."""

import math

import pytest

from quadscout.common import protocol as fi
from quadscout.common.protocol import ControllerStatus, MissionOrder
from quadscout.services.mission.mission import EXPLORING, IDLE, LANDED, LANDING, RETURNING, Mission
from quadscout.services.mission.params import MissionParams


def fs(stamp, state, pos=(5.0, 5.0, 0.6), seq=2, outcome=fi.DESTINATION_NOT_REACHED):
    return ControllerStatus(stamp=stamp, state=state, mode=fi.MODE_NAVIGATION, armed=True, outcome=outcome,
                            goal_id=None, destination=None, waypoint_index=0, waypoint_count=0, position=pos,
                            yaw=0.0, pose_stale=False, speed_limit=math.inf, mission_seq=seq)


def status_of(m: Mission, stamp: float) -> dict:
    """What mission/status carries of the mission `m` at `stamp` (as the service publishes it)."""
    _, st = m.step(stamp, None, fs(stamp, fi.HOVERING, seq=m._seq))
    return {"stamp": stamp, "phase": st.phase, "reason": st.reason, "elapsed": st.elapsed, "home": st.home,
            "phase_started": st.phase_started}


def exploring_mission() -> Mission:
    m = Mission()
    m.step(0.0, None, fs(0.0, fi.GROUND_AT_REST, pos=(1.0, 2.0, 0.0), seq=-1))
    m.step(0.1, None, fs(0.1, fi.GROUND_AT_REST, pos=(1.0, 2.0, 0.0), seq=-1))  # takeoff, home (1, 2)
    m.step(3.0, None, fs(3.0, fi.HOVERING, seq=1))  # navigate
    assert m.phase == EXPLORING and m.home == (1.0, 2.0)
    return m


def test_a_restart_while_exploring_goes_on_exploring_with_the_same_home() -> None:
    old = exploring_mission()
    status = status_of(old, 40.0)
    new = Mission()
    new.resume(status, MissionOrder("navigate", old._seq))
    cmd, st = new.step(40.5, {"done": False}, fs(40.5, fi.FLYING_TO_DESTINATION))
    assert st.phase == EXPLORING and st.home == (1.0, 2.0)
    assert cmd is not None and cmd.kind == "navigate" and cmd.seq == old._seq  # a repeat: flight ignores it
    assert st.elapsed == pytest.approx(40.5)  # the mission clock goes on from the first run's start
    cmd, st = new.step(60.0, {"done": True, "reason": "no point left", "return_path": [(3.0, 3.0)]},
                       fs(60.0, fi.HOVERING))
    assert st.phase == RETURNING and cmd.kind == "goto" and cmd.seq == old._seq + 1
    assert cmd.waypoints[-1] == (1.0, 2.0)  # home is where the first run took off


def test_a_restart_on_the_way_home_lands_when_flight_arrives() -> None:
    m = Mission()
    goto = MissionOrder("goto", 3, ((3.0, 3.0), (1.0, 2.0)))
    m.resume({"stamp": 80.0, "phase": RETURNING, "reason": "navigation done: no point left", "elapsed": 79.9,
              "home": (1.0, 2.0), "phase_started": 70.0}, goto)
    cmd, st = m.step(80.1, None, fs(80.1, fi.FLYING_TO_DESTINATION, seq=3))
    assert st.phase == RETURNING and cmd.kind == "goto" and cmd.seq == 3
    cmd, st = m.step(90.0, None, fs(90.0, fi.HOVERING, pos=(1.0, 2.0, 0.6), seq=3,
                                    outcome=fi.DESTINATION_REACHED))
    assert st.phase == LANDING and cmd.kind == "land" and cmd.seq == 4
    cmd, st = m.step(95.0, None, fs(95.0, fi.LANDED, pos=(1.0, 2.0, 0.0), seq=4))
    assert st.phase == LANDED and st.finished and st.success


def test_the_return_timeout_counts_from_when_the_first_run_began_returning() -> None:
    p = MissionParams()
    m = Mission(p)
    m.resume({"stamp": 100.0, "phase": RETURNING, "reason": "navigation done", "elapsed": 99.0,
              "home": (0.0, 0.0), "phase_started": 100.0 - p.return_timeout + 1.0},
             MissionOrder("goto", 3, ((0.0, 0.0),)))
    cmd, st = m.step(101.5, None, fs(101.5, fi.FLYING_TO_DESTINATION, seq=3))
    assert st.phase == LANDING and "return timeout" in st.reason and not st.success


def test_a_problem_before_the_restart_still_spoils_success() -> None:
    m = Mission()
    m.resume({"stamp": 50.0, "phase": LANDING, "reason": "navigation done; return blocked", "elapsed": 49.0,
              "home": (0.0, 0.0), "phase_started": 49.0}, MissionOrder("land", 5))
    _, st = m.step(51.0, None, fs(51.0, fi.LANDED, seq=5))
    assert st.phase == LANDED and not st.success


def test_a_bad_phase_is_refused() -> None:
    with pytest.raises(ValueError, match="phase"):
        Mission().resume({"stamp": 1.0, "phase": "Flying", "elapsed": 1.0}, None)
    assert Mission().phase == IDLE
