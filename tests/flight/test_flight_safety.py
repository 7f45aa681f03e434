import math

import numpy as np
import pytest

from quadscout.services.flight.safety import free_distance, limit_velocity, stopping_speed_limit

ANGLES = np.deg2rad(-135.0 + 0.25 * np.arange(1081))


def wall_ahead(d: float) -> np.ndarray:
    """Ranges to an infinite wall x = d in front (beams that never meet it return inf)."""
    c = np.cos(ANGLES)
    r = np.full(ANGLES.shape, np.inf)
    r[c > 1e-6] = d / c[c > 1e-6]
    return np.where(r > 30.0, np.inf, r)


def test_free_distance_wall_ahead():
    assert math.isclose(free_distance(wall_ahead(3.0), ANGLES, 0.0, 0.5), 2.5, abs_tol=1e-6)
    # Travelling sideways along the wall: nothing on the way.
    assert math.isinf(free_distance(wall_ahead(3.0), ANGLES, math.pi / 2, 0.5))


def test_stopping_limit_formula():
    a, tr, rad, m = 2.0, 0.0, 0.3, 0.2
    v = stopping_speed_limit(wall_ahead(3.0), ANGLES, 0.0, a, tr, rad, m)
    assert math.isclose(v, math.sqrt(2 * a * 2.5), rel_tol=1e-6)
    tr = 0.5
    v = stopping_speed_limit(wall_ahead(3.0), ANGLES, 0.0, a, tr, rad, m)
    assert math.isclose(v * tr + v * v / (2 * a), 2.5, rel_tol=1e-6)  # it stops exactly at the margin


def test_limit_is_zero_when_too_close_and_allows_backing_off():
    r = wall_ahead(0.4)
    assert stopping_speed_limit(r, ANGLES, 0.0, 2.0, 0.2, 0.3, 0.2) == 0.0
    vx, vy, _ = limit_velocity(1.0, 0.0, r, ANGLES, 2.0, 0.2, 0.3, 0.2)
    assert (vx, vy) == (0.0, 0.0)
    # Moving away from the wall is not limited (the LIDAR sees nothing behind in this scan).
    vx, vy, lim = limit_velocity(-0.5, 0.0, r, ANGLES, 2.0, 0.2, 0.3, 0.2)
    assert (vx, vy) == (-0.5, 0.0) and math.isinf(lim)


def test_corridor_width_and_invalid_beams():
    r = np.full(ANGLES.shape, np.inf)
    i = int(np.argmin(np.abs(ANGLES - np.deg2rad(10.0))))  # a post 10 deg left at 2 m: lateral 0.35 m
    r[i] = 2.0
    assert math.isinf(free_distance(r, ANGLES, 0.0, 0.3))
    assert free_distance(r, ANGLES, 0.0, 0.4) < 2.0
    r[i] = 0.01  # below range_min: an invalid return, ignored
    assert math.isinf(free_distance(r, ANGLES, 0.0, 0.4, range_min=0.1))
    r[i] = np.nan
    assert math.isinf(free_distance(r, ANGLES, 0.0, 0.4))


def test_scaling_keeps_direction():
    vx, vy, lim = limit_velocity(0.6, 0.8, wall_ahead(0.7), ANGLES, 1.0, 0.0, 0.3, 0.2)
    assert math.isclose(math.hypot(vx, vy), lim, rel_tol=1e-9) and lim < 1.0
    assert math.isclose(math.atan2(vy, vx), math.atan2(0.8, 0.6), abs_tol=1e-12)


def test_point_beside_the_path_does_not_stop_and_contacts_slide():
    from quadscout.services.flight.safety import slide_off_contacts

    # A door edge 0.45 m to the left, level with the vehicle (inside the 0.5 m margin).
    r = np.full(ANGLES.shape, np.inf)
    i = int(np.argmin(np.abs(ANGLES - np.pi / 2)))
    r[i] = 0.45
    # Straight ahead: the swept disc has already passed it (along = 0): not on the way.
    vx, vy, _ = limit_velocity(0.5, 0.0, r, ANGLES, 1.5, 0.25, 0.3, 0.2)
    assert vx == pytest.approx(0.5) and vy == pytest.approx(0.0, abs=1e-12)
    # Ahead-left, towards it: the component towards the contact is removed, the rest kept.
    vx, vy = slide_off_contacts(0.5, 0.3, r, ANGLES, 0.5)
    assert vx == pytest.approx(0.5) and vy == pytest.approx(0.0, abs=1e-3)
    # Away from it: untouched.
    assert slide_off_contacts(0.2, -0.3, r, ANGLES, 0.5) == (0.2, -0.3)
    # Boxed in on all sides within the margin: no approaching direction left -> stop.
    box = np.full(ANGLES.shape, 0.3)
    assert limit_velocity(0.3, 0.1, box, ANGLES, 1.5, 0.25, 0.3, 0.2)[:2] == (0.0, 0.0)
