"""The 90° the LIDAR cannot see is not free space (issue 18): a wall that came behind the vehicle by a turn in place
still limits a command that backs it up (safety.BlindSectorMemory)."""

import math

import numpy as np

from quadscout.common import protocol as fi
from quadscout.services.flight.controller import FlightController, Resume
from quadscout.services.flight.params import FlightParams
from quadscout.services.flight.safety import BlindSectorMemory, limit_velocity

ANGLES = np.deg2rad(-135.0 + 0.25 * np.arange(1081))
WALL_X = -0.8  # a panel along y at x = -0.8 m (world), |y| <= 0.5 m; the vehicle at the origin
# its free distance backing up: 0.8 - (radius 0.3 + margin 0.2) = 0.3 m, from which it stops from 0.645 m/s
STOP_SPEED = -1.5 * 0.25 + math.sqrt((1.5 * 0.25) ** 2 + 2 * 1.5 * 0.3)


def scan_of_wall(yaw: float) -> np.ndarray:
    """Ranges to the panel from the origin with heading `yaw`: inf where a beam misses it."""
    world = ANGLES + yaw
    with np.errstate(divide="ignore", invalid="ignore"):
        r = WALL_X / np.cos(world)
        y = r * np.sin(world)
    return np.where((r > 0) & np.isfinite(r) & (np.abs(y) <= 0.5), r, np.inf)


def test_a_wall_seen_before_a_turn_limits_backing_into_it() -> None:
    mem = BlindSectorMemory()
    mem.add(0.0, (0.0, 0.0, math.pi), scan_of_wall(math.pi), ANGLES)  # facing the wall: seen
    now = scan_of_wall(0.0)  # turned round: the wall is in the blind sector
    assert not np.isfinite(now).any()
    p = FlightParams()
    args = (p.max_deceleration, p.reaction_time, p.vehicle_radius, p.safety_margin)
    vx, _, limit = limit_velocity(-1.0, 0.0, now, ANGLES, *args)
    assert vx == -1.0 and limit == math.inf  # the current scan alone lets it back into the wall at 1 m/s
    br, ba = mem.blind_points((0.0, 0.0, 0.0), ANGLES.min(), ANGLES.max())
    assert len(br) > 5 and np.all(np.abs(ba) > math.radians(135.0))
    vx, _, limit = limit_velocity(-1.0, 0.0, np.concatenate([now, br]), np.concatenate([ANGLES, ba]), *args)
    assert abs(vx + STOP_SPEED) < 1e-3 and abs(limit - STOP_SPEED) < 1e-3  # slowed to what stops in time


def test_the_controller_uses_the_memory_for_a_hover_that_backs_up() -> None:
    fc = FlightController(FlightParams(), 0.6)
    fc.resume(Resume(fi.HOVERING, fi.MODE_MISSION, 1, armed=True))
    for k, yaw in enumerate(np.linspace(math.pi, 0.0, 30)):  # a turn in place, scanning the wall as it goes
        t = 0.1 * k
        fc.on_pose(t, 0.0, 0.0, 0.6, float(yaw))
        fc.on_scan(scan_of_wall(float(yaw)), ANGLES, stamp=t)
        fc.step(t)
    r, a = fc.scan_with_memory()
    assert len(r) > len(ANGLES) and np.all(np.abs(a[len(ANGLES):]) > math.radians(135.0))
    vx, vy, limit = fc._safe(-1.0, 0.0, 3.0)
    assert abs(vx + STOP_SPEED) < 0.05, (vx, limit)  # hovering, turned away from the panel: still limited
    old = BlindSectorMemory(horizon=5.0)
    old.add(0.0, (0.0, 0.0, math.pi), scan_of_wall(math.pi), ANGLES)
    old.add(6.0, (0.0, 0.0, 0.0), scan_of_wall(0.0), ANGLES)
    assert len(old.blind_points((0.0, 0.0, 0.0), ANGLES.min(), ANGLES.max())[0]) == 0  # forgotten after 5 s
