"""The service mains' own logic, without the bus: the navigation's way home on a hand-made grid."""

from __future__ import annotations

import math

import numpy as np

from common.grids import GridSpec
from services.navigation.main import navgrid_of, plan_home
from services.navigation.params import TargetParams


def two_rooms() -> tuple[GridSpec, np.ndarray]:
    """10 m x 6 m at 0.05 m, all known free, walls round the edge and a partition at x = 5 m with a 1.5 m
    door at y in [4, 5.5]."""
    spec = GridSpec(0.0, 0.0, 0.05, 200, 120)
    occ = np.zeros(spec.shape, np.int8)
    occ[:2, :] = occ[-2:, :] = 100
    occ[:, :2] = occ[:, -2:] = 100
    occ[:, 99:101] = 100
    occ[80:110, 99:101] = 0  # the door, y 4.0-5.5 m
    return spec, occ


def test_plan_home_straight_when_flyable():
    spec, occ = two_rooms()
    p = TargetParams()
    wps = plan_home(p, navgrid_of(p, spec, occ), (2.0, 2.0), (4.0, 3.0))
    assert wps == [(4.0, 3.0)]


def test_plan_home_goes_through_the_door():
    spec, occ = two_rooms()
    p = TargetParams()
    wps = plan_home(p, navgrid_of(p, spec, occ), (8.0, 1.5), (2.0, 1.5))
    assert wps is not None and wps[-1] == (2.0, 1.5)
    # the legs cross the partition (x = 5 m), and only in the door
    pts = [(8.0, 1.5), *wps]
    crossings = 0
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        for t in np.linspace(0.0, 1.0, 200):
            x, y = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
            if abs(x - 5.0) < 0.06:
                crossings += 1
                assert 4.0 <= y <= 5.5, (x, y, wps)
    assert crossings > 0, wps


def test_plan_home_none_when_walled_off():
    spec, occ = two_rooms()
    occ[80:110, 99:101] = 100  # close the door
    p = TargetParams()
    assert plan_home(p, navgrid_of(p, spec, occ), (8.0, 1.5), (2.0, 1.5)) is None


def test_plan_home_at_home():
    spec, occ = two_rooms()
    p = TargetParams()
    assert plan_home(p, navgrid_of(p, spec, occ), (2.0, 1.5), (2.1, 1.5)) == [(2.1, 1.5)]
    assert math.isclose(2.1, plan_home(p, navgrid_of(p, spec, occ), (2.0, 1.5), (2.1, 1.5))[0][0])


def test_flight_lands_when_z_stops_falling_above_landed_altitude():
    """Seen end to end: on the ground the estimate's z read 0.10-0.6 m, above landed_altitude, and the
    vehicle stayed in Landing for ever. The controller now counts a stall in descent as touch-down."""
    from services.flight import interface as fi
    from services.flight.controller import FlightController
    from services.flight.interface import MissionCommand

    fc = FlightController()
    fc.on_pose(0.0, 1.0, 1.0, 0.0, 0.0)
    fc.on_mission_command(MissionCommand("takeoff", 1))
    fc.state = fi.HOVERING  # airborne at 0.5 m
    fc.on_mission_command(MissionCommand("land", 2))
    assert fc.state == fi.LANDING
    t, z = 0.0, 0.5
    states = []
    while t < 10.0:
        z = max(0.12, z - 0.3 * 0.02)  # descends at land_speed, then rests on its legs at 0.12 m
        fc.on_pose(t, 1.0, 1.0, z, 0.0)
        _, armed, st = fc.step(t)
        states.append((t, st.state, armed))
        t += 0.02
    landed = [s for s in states if s[1] == fi.LANDED]
    assert landed, states[-1]
    t_landed = landed[0][0]
    # not before z stopped falling ((0.5 - 0.12) m at 0.3 m/s) plus the stall time, nor much after; disarmed
    assert (0.5 - 0.12) / 0.3 + fc.p.land_stall_time - 0.1 <= t_landed <= (0.5 / 0.3) + fc.p.land_stall_time + 0.5
    assert not states[-1][2]
