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
