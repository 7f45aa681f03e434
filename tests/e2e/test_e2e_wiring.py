"""The service mains' own logic, without the bus: the navigation's way home on a hand-made grid."""

from __future__ import annotations

import math

import numpy as np

from quadscout.common.grids import GridSpec
from quadscout.services.navigation.main import navgrid_of
from quadscout.services.navigation.params import TargetParams
from quadscout.services.navigation.target import plan_home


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


def _wall_scan(distance: float) -> tuple[np.ndarray, np.ndarray]:
    """A 270° scan (body frame) of an infinite wall parallel to the x axis, `distance` m to the left."""
    a = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 1081)
    with np.errstate(divide="ignore"):
        r = np.where(np.sin(a) > 1e-6, distance / np.sin(a), np.inf)
    return np.minimum(r, 30.0), a


def test_safety_lets_a_vehicle_near_a_wall_move_along_and_away_not_towards():
    """Seen end to end: a vehicle closer than radius + margin to a pillar was held at zero speed for ever."""
    from quadscout.services.flight.safety import limit_velocity

    r, a = _wall_scan(0.4)  # inside radius 0.3 + margin 0.2
    args = (r, a, 1.5, 0.25, 0.3, 0.2, 0.0, 30.0)
    vx, vy, _ = limit_velocity(0.5, 0.0, *args)  # along the wall
    assert vx > 0.3 and abs(vy) < 1e-6
    vx, vy, _ = limit_velocity(0.0, -0.5, *args)  # away from it
    assert vy < -0.3
    vx, vy, _ = limit_velocity(0.0, 0.5, *args)  # towards it
    assert vy <= 1e-9
    vx, vy, _ = limit_velocity(0.4, 0.3, *args)  # diagonally towards: only the along part is left
    assert vy <= 1e-9 and vx > 0.2
    # far from the wall nothing changes, and a wall ahead still stops it
    r2, a2 = _wall_scan(3.0)
    assert limit_velocity(0.5, 0.0, r2, a2, 1.5, 0.25, 0.3, 0.2, 0.0, 30.0)[:2] == (0.5, 0.0)
    front = np.where(np.abs(a) < math.pi / 2, 0.45 / np.maximum(np.cos(a), 1e-6), 30.0)
    assert limit_velocity(0.5, 0.0, np.minimum(front, 30.0), a, 1.5, 0.25, 0.3, 0.2, 0.0, 30.0)[0] < 0.05


def test_drift_towards_a_wall_is_braked_even_when_the_command_points_elsewhere():
    """Seen end to end: after a turn near a door edge the vehicle kept moving the old way and touched it."""
    from quadscout.services.flight.safety import limit_drift

    r, a = _wall_scan(0.6)  # wall 0.6 m to the left
    args = (r, a, 1.5, 0.25, 0.3, 0.2, 0.0, 30.0)
    # drifting left at 0.5 m/s, command forward and a little left: the left part goes
    vx, vy, braking = limit_drift(0.5, 0.2, 0.0, 0.5, *args)
    assert braking and vy <= 1e-9 and abs(vx - 0.5) < 1e-9
    # the same drift far from the wall changes nothing
    r3, a3 = _wall_scan(5.0)
    assert limit_drift(0.5, 0.2, 0.0, 0.5, r3, a3, 1.5, 0.25, 0.3, 0.2, 0.0, 30.0) == (0.5, 0.2, False)
    # drifting away from the wall near it: no braking
    assert limit_drift(0.5, 0.0, 0.0, -0.5, *args)[2] is False
