"""Stopping-distance speed limit from a LIDAR scan.

The vehicle must be able to stop before the nearest obstacle on its way. With reaction time t_r and
braking deceleration a, the distance needed to stop from speed v is

    d_stop(v) = v t_r + v² / (2 a)

so the largest safe speed for a free distance d is the positive root

    v_max(d) = -a t_r + sqrt((a t_r)² + 2 a d)          (= sqrt(2 a d) when t_r = 0)

The free distance d is how far a disc of radius c = radius + margin can move along the direction of
travel u before it touches a scan point p (body frame, LIDAR at the body origin): p is on the way when
its along-track offset p·u > 0 and its lateral offset l = |p × u| < c, and the disc touches it after

    d = p·u − sqrt(c² − l²)

(the swept-disc distance: a point just beside the path, l ≈ c, does not stop the vehicle — it can pass
a door edge it clears). d is the minimum over the points on the way.
Beams that returned nothing (inf, NaN, outside [range_min, range_max]) are free space.
"""

from __future__ import annotations

import math

import numpy as np

CONTACT_SLACK = 0.02  # m: see limit_velocity
CONTACT_STEP = 0.1  # s: the look-ahead of the near-contact check in limit_velocity


def free_distance(
    ranges: np.ndarray,
    angles: np.ndarray,
    direction: float,
    clearance: float,
    range_min: float = 0.0,
    range_max: float = math.inf,
) -> float:
    """Free distance (m) along `direction` (rad, scan/body frame) for a body of half-width `clearance` (m).

    Returns the distance a disc of radius `clearance` can advance before touching the nearest scan point
    (may be negative: already too close); inf when nothing is on the way.
    """
    r = np.asarray(ranges, dtype=float)
    a = np.asarray(angles, dtype=float)
    valid = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    if not np.any(valid):
        return math.inf
    r, a = r[valid], a[valid]
    px, py = r * np.cos(a), r * np.sin(a)
    ux, uy = math.cos(direction), math.sin(direction)
    along = px * ux + py * uy
    lateral = np.abs(px * uy - py * ux)
    on_way = (along > 1e-9) & (lateral < clearance)
    if not np.any(on_way):
        return math.inf
    return float(np.min(along[on_way] - np.sqrt(clearance**2 - lateral[on_way] ** 2)))


def stopping_speed_limit(
    ranges: np.ndarray,
    angles: np.ndarray,
    direction: float,
    max_deceleration: float,
    reaction_time: float,
    vehicle_radius: float,
    margin: float,
    range_min: float = 0.0,
    range_max: float = math.inf,
) -> float:
    """Largest speed (m/s) along `direction` (rad, body frame) from which the vehicle stops in time.

    0 when an obstacle is already within vehicle_radius + margin on the way; inf when nothing is on the way.
    """
    d = free_distance(ranges, angles, direction, vehicle_radius + margin, range_min, range_max)
    if math.isinf(d):
        return math.inf
    if d <= 0.0:
        return 0.0
    a, tr = max_deceleration, reaction_time
    return -a * tr + math.sqrt((a * tr) ** 2 + 2.0 * a * d)


def slide_off_contacts(
    vx: float,
    vy: float,
    ranges: np.ndarray,
    angles: np.ndarray,
    clearance: float,
    range_min: float = 0.0,
    range_max: float = math.inf,
    iterations: int = 4,
) -> tuple[float, float]:
    """Remove the velocity components towards scan points already within `clearance` (m), nearest first.

    Without this a vehicle that drifted within the margin of a door edge would be held at zero speed (every
    direction with a forward component "hits" the point); with it, it slides along and away.
    """
    r = np.asarray(ranges, dtype=float)
    a = np.asarray(angles, dtype=float)
    close = np.isfinite(r) & (r >= range_min) & (r <= range_max) & (r < clearance)
    if not np.any(close):
        return vx, vy
    order = np.argsort(r[close])
    nx, ny = np.cos(a[close])[order], np.sin(a[close])[order]
    for _ in range(iterations):
        dots = nx * vx + ny * vy
        bad = np.nonzero(dots > 1e-9)[0]
        if bad.size == 0:
            break
        k = bad[0]
        vx, vy = vx - dots[k] * nx[k], vy - dots[k] * ny[k]
    else:
        if np.any(nx * vx + ny * vy > 1e-9):
            return 0.0, 0.0  # boxed in: no direction that approaches nothing; stop
    return float(vx), float(vy)


def _nearest_return(r: np.ndarray, range_min: float, range_max: float) -> tuple[np.ndarray, float]:
    """(mask of the valid returns, the nearest valid range in m, inf if none) of a scan's ranges."""
    valid = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    return valid, float(np.min(r[valid])) if np.any(valid) else math.inf


def limit_velocity(
    vx: float,
    vy: float,
    ranges: np.ndarray,
    angles: np.ndarray,
    max_deceleration: float,
    reaction_time: float,
    vehicle_radius: float,
    margin: float,
    range_min: float = 0.0,
    range_max: float = math.inf,
) -> tuple[float, float, float]:
    """Slide off points within the margin, then scale a body-frame velocity (m/s) to the stopping limit.

    Returns (vx, vy, limit) where limit is the speed limit in the velocity's direction (inf if none).
    """
    # Already closer than radius + margin to something (drifted, or a goal next to an obstacle): the vehicle
    # may move along or away from it but not towards it. The component towards the nearest point is removed,
    # and the step must not bring any point closer than the nearest is now (less CONTACT_SLACK); the swept
    # disc of the stopping limit shrinks to that distance. With the full disc every direction with a forward
    # component "hits" the near points and the vehicle is held at zero speed for ever (seen end to end:
    # pinned against a pillar on the way home).
    r = np.asarray(ranges, dtype=float)
    a = np.asarray(angles, dtype=float)
    valid, nearest = _nearest_return(r, range_min, range_max)
    if nearest < vehicle_radius + margin:
        px, py = r[valid] * np.cos(a[valid]), r[valid] * np.sin(a[valid])
        k = int(np.argmin(r[valid]))
        nx, ny = px[k] / nearest, py[k] / nearest
        dot = vx * nx + vy * ny
        if dot > 0.0:
            vx, vy = vx - dot * nx, vy - dot * ny
        after = float(np.min(np.hypot(px - vx * CONTACT_STEP, py - vy * CONTACT_STEP)))
        if after < nearest - CONTACT_SLACK / 4:
            return 0.0, 0.0, 0.0
        margin = max(nearest - CONTACT_SLACK - vehicle_radius, CONTACT_SLACK - vehicle_radius)
    speed = math.hypot(vx, vy)
    if speed < 1e-9:
        return 0.0, 0.0, math.inf
    vmax = stopping_speed_limit(
        ranges,
        angles,
        math.atan2(vy, vx),
        max_deceleration,
        reaction_time,
        vehicle_radius,
        margin,
        range_min,
        range_max,
    )
    if speed <= vmax:
        return vx, vy, vmax
    s = vmax / speed
    return vx * s, vy * s, vmax


def limit_drift(
    vx: float,
    vy: float,
    actual_vx: float,
    actual_vy: float,
    ranges: np.ndarray,
    angles: np.ndarray,
    max_deceleration: float,
    reaction_time: float,
    vehicle_radius: float,
    margin: float,
    range_min: float = 0.0,
    range_max: float = math.inf,
) -> tuple[float, float, bool]:
    """The stopping limit on the vehicle's actual direction of travel (body frame, m/s), not only on the
    commanded one: after a turn the vehicle keeps moving the old way for a while (inertia), and the command's
    direction may be clear while the actual one is not. If the actual speed exceeds the stopping limit in its
    direction, the command loses its component along that direction (so the vehicle's velocity loop brakes
    it). Returns (vx, vy, braking)."""
    speed = math.hypot(actual_vx, actual_vy)
    if speed < 0.05:
        return vx, vy, False
    _, nearest = _nearest_return(np.asarray(ranges, dtype=float), range_min, range_max)
    if math.isfinite(nearest):  # as limit_velocity: a disc no larger than the present clearance
        margin = max(min(margin, nearest - CONTACT_SLACK - vehicle_radius), CONTACT_SLACK - vehicle_radius)
    ux, uy = actual_vx / speed, actual_vy / speed
    vmax = stopping_speed_limit(ranges, angles, math.atan2(uy, ux), max_deceleration, reaction_time,
                                vehicle_radius, margin, range_min, range_max)
    if speed <= vmax:
        return vx, vy, False
    along = vx * ux + vy * uy
    if along > 0.0:
        vx, vy = vx - along * ux, vy - along * uy
    return vx, vy, True


class BlindSectorMemory:
    """Scan points seen in the last `horizon` s, kept in the world frame, for the sector the LIDAR cannot see now.

    A 270° LIDAR leaves 90° behind the vehicle unseen, and an unseen direction counts as free: a hold or a
    velocity request that backs the vehicle up, or a wall that came behind it by a turn in place (a look-around),
    was not limited at all. The stopping limit therefore takes, besides the current scan, the points of recent
    scans (one every `every` s, within `radius` m, one per `cell` m: the newest) that now lie in the blind sector,
    each seen from where the vehicle is now (`blind_points`). Positions in m, angles in rad, times in s of sim time.
    """

    def __init__(self, horizon: float = 5.0, radius: float = 3.0, cell: float = 0.05, every: float = 0.2) -> None:
        self.horizon, self.radius, self.cell, self.every = horizon, radius, cell, every
        self._pts = np.zeros((0, 2))  # world x, y (m), one per cell
        self._stamps = np.zeros(0)  # when each was last seen (s)
        self._last = -math.inf

    def add(self, stamp: float, pose: tuple[float, float, float], ranges: np.ndarray, angles: np.ndarray,
            range_min: float = 0.0, range_max: float = math.inf) -> None:
        """A scan (body-frame ranges and angles) taken at `pose` (x, y, yaw): its near returns, in the world."""
        if stamp - self._last < self.every:
            return  # a few scans a second are enough: the vehicle moves centimetres between them
        self._last = stamp
        r = np.asarray(ranges, float)
        a = np.asarray(angles, float)
        keep = np.isfinite(r) & (r >= range_min) & (r <= min(range_max, self.radius))
        x, y, yaw = pose
        new = np.column_stack([x + r[keep] * np.cos(a[keep] + yaw), y + r[keep] * np.sin(a[keep] + yaw)])
        pts = np.vstack([new, self._pts])  # the newest first: np.unique keeps the first of each cell
        stamps = np.concatenate([np.full(len(new), float(stamp)), self._stamps])
        fresh = stamp - stamps <= self.horizon
        pts, stamps = pts[fresh], stamps[fresh]
        _, first = np.unique(np.floor(pts / self.cell).astype(np.int64), axis=0, return_index=True)
        self._pts, self._stamps = pts[first], stamps[first]

    def blind_points(self, pose: tuple[float, float, float], angle_min: float,
                     angle_max: float) -> tuple[np.ndarray, np.ndarray]:
        """(ranges, angles) in the body frame at `pose` of the remembered points outside the current scan's
        field of view [angle_min, angle_max] (rad)."""
        if not len(self._pts):
            return np.zeros(0), np.zeros(0)
        x, y, yaw = pose
        dx, dy = self._pts[:, 0] - x, self._pts[:, 1] - y
        r = np.hypot(dx, dy)
        a = np.arctan2(dy, dx) - yaw
        a = (a + math.pi) % (2 * math.pi) - math.pi
        blind = ((a < angle_min) | (a > angle_max)) & (r <= self.radius)
        return r[blind], a[blind]
