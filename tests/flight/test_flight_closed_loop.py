"""Closed loop on a point-mass vehicle: take off to 0.5 m, fly a 3-waypoint path, land."""

import math

import numpy as np
import pytest
from pointmass import SONAR_MAX, SONAR_MIN, PointMass, sonar_range

from quadscout.common import protocol as fi
from quadscout.common.protocol import MissionOrder
from quadscout.services.flight.controller import FlightController
from quadscout.services.flight.params import FlightParams, thesis_profile

ANGLES = np.deg2rad(-135.0 + 0.25 * np.arange(1081))
PATH = ((3.0, 0.0), (3.0, 3.0), (0.0, 3.0))


def room_scan(pos, yaw, half=6.0):
    """Ranges from pos (x, y) to the walls of the square room [-half, half]^2 (a hand-made LIDAR)."""
    a = ANGLES + yaw
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (half - pos[0]) / c, np.where(c < 0, (-half - pos[0]) / c, np.inf))
        ty = np.where(s > 0, (half - pos[1]) / s, np.where(s < 0, (-half - pos[1]) / s, np.inf))
    return np.minimum(tx, ty)


def fly(params: FlightParams, t_max: float):
    fc = FlightController(params)
    veh = PointMass(x=0.0, y=0.0, z=0.0, yaw=0.3)
    dt, t = 0.02, 0.0
    fc.on_mission_command(MissionOrder("takeoff", 0))
    log = {
        "max_z": 0.0,
        "hover_z": None,
        "reached_at": None,
        "reached_pos": None,
        "landed_at": None,
        "min_wall": math.inf,
    }
    while t < t_max:
        fc.on_pose(t, *veh.pos, veh.yaw, float(veh.vel[2]))
        fc.on_scan(room_scan(veh.pos, veh.yaw), ANGLES, stamp=t)
        fc.on_sonar(t, sonar_range(float(veh.pos[2])), SONAR_MIN, SONAR_MAX)
        cmd, arm, st = fc.step(t)
        if st.state == fi.HOVERING and fc._mission_seq == 0:
            log["hover_z"] = float(veh.pos[2])
            fc.on_mission_command(MissionOrder("goto", 1, waypoints=PATH))
        elif st.state == fi.HOVERING and st.outcome == fi.DESTINATION_REACHED and fc._mission_seq == 1:
            log["reached_at"], log["reached_pos"] = t, veh.pos.copy()
            fc.on_mission_command(MissionOrder("land", 2))
        elif st.state == fi.LANDED:
            log["landed_at"], log["landed_z"] = t, float(veh.pos[2])
            break
        veh.step(cmd, arm, dt)
        log["max_z"] = max(log["max_z"], float(veh.pos[2]))
        log["min_wall"] = min(log["min_wall"], 6.0 - float(np.max(np.abs(veh.pos[:2]))))
        t += dt
    return fc, veh, log


@pytest.mark.parametrize("profile", ["ours", "thesis"])
def test_takeoff_path_land(profile):
    params = FlightParams() if profile == "ours" else thesis_profile()
    fc, veh, log = fly(params, t_max=40.0 if profile == "ours" else 150.0)
    p = fc.p
    assert log["hover_z"] is not None and abs(log["hover_z"] - 0.5) < p.altitude_tolerance
    assert log["max_z"] < 0.5 + 0.1  # no large overshoot
    assert log["reached_at"] is not None
    assert math.dist(log["reached_pos"][:2], PATH[-1]) < p.position_tolerance
    assert abs(log["reached_pos"][2] - 0.5) < 0.1
    assert log["landed_at"] is not None and log["landed_z"] == 0.0  # the motors cut on the floor, not above
    assert math.dist(veh.pos[:2], PATH[-1]) < p.position_tolerance + 0.1  # landed where it was told
    if profile == "ours":
        assert log["reached_at"] < 25.0  # ours is faster than the thesis's gains
    # The intermediate waypoints were passed (the path was flown, not cut across).
    passed = [
        s for _, a, b, s in fc.transitions if a == fi.FLYING_TO_DESTINATION and b == fi.CORRECTING_HEADING
    ]
    assert len(passed) >= 2
