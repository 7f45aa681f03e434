"""Scan input checks and the projection of a tilted scan onto the horizontal plane.

The LIDAR is mounted under the body (thesis §4.1.2.1, Fig. 4.4), its scan plane the body's x-y plane, its
origin `offset_z` below the body origin. With the vehicle at roll phi and pitch theta, a beam of range r at
angle a has, in the level frame (yaw removed, z up, origin at the body):

    p = R(phi, theta, 0) ([r cos a, r sin a, 0] + [0, 0, offset_z])    (R = Ry(theta) Rx(phi), geometry)

Its horizontal part (p_x, p_y) is what the 2D matcher and map see. With the sensor at height h above the floor
the floor lies at z_f = offset_z_level - h; an end point with p_z < z_f + floor_margin hit the floor (a LIDAR
tilted by a few degrees at 0.5 m sees the floor a few metres out) and one with p_z > z_f + wall_height went
over the walls: both are dropped.
"""

from __future__ import annotations

import math

import numpy as np

from quadscout.common.geometry import rpy_to_matrix


def validate_scan(ranges, angles, expected_beams: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Check a scan and return (ranges, angles) as float64 arrays.

    ranges: m, one per beam; +inf (or >= range_max, filtered later) means no return. NaN is refused, as is a
    negative range. angles: rad in the sensor frame (counter-clockwise from forward), one per beam, strictly
    monotonic, spanning at most one turn. Raises ValueError with the reason.
    """
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    if r.ndim != 1 or a.ndim != 1:
        raise ValueError(f"scan ranges and angles must be 1-D, got shapes {r.shape} and {a.shape}")
    if r.size < 2:
        raise ValueError(f"scan has {r.size} beams, need at least 2")
    if expected_beams is not None and r.size != expected_beams:
        raise ValueError(f"scan has {r.size} beams, expected {expected_beams}")
    if a.size != r.size:
        raise ValueError(f"angle spec gives {a.size} angles for {r.size} ranges")
    if np.isnan(r).any():
        raise ValueError(f"scan has {int(np.isnan(r).sum())} NaN ranges")
    if (r < 0).any():
        raise ValueError("scan has negative ranges")
    if not np.isfinite(a).all():
        raise ValueError("angle spec has non-finite angles")
    d = np.diff(a)
    if not ((d > 0).all() or (d < 0).all()):
        raise ValueError("angles are not strictly monotonic")
    if abs(a[-1] - a[0]) > 2.0 * math.pi + 1e-9:
        raise ValueError(f"angle spec spans {math.degrees(abs(a[-1] - a[0])):.1f} deg, more than one turn")
    return r, a


def project_scan(
    ranges: np.ndarray,
    angles: np.ndarray,
    roll: float = 0.0,
    pitch: float = 0.0,
    range_min: float = 0.1,
    range_max: float = 30.0,
    height: float = 0.5,
    offset_z: float = 0.0,
    floor_margin: float = 0.15,
    wall_height: float = 2.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """End points of valid hits on the horizontal plane, level frame with the body origin at 0 (m).

    Returns (x, y, sensor_xy): the kept end points and the horizontal position of the sensor origin (where
    rays start when the map is updated). Beams outside [range_min, range_max), floor hits and hits above the
    walls are dropped; see the module docstring.
    """
    ok = (ranges >= range_min) & (ranges < range_max)
    r = ranges[ok]
    a = angles[ok]
    bx = r * np.cos(a)
    by = r * np.sin(a)
    if roll == 0.0 and pitch == 0.0:
        # level: every end point is at the sensor's height, so the floor/ceiling test keeps all or none
        if not (floor_margin <= height <= wall_height):
            return bx[:0], by[:0], np.zeros(2)
        return bx, by, np.zeros(2)
    R = rpy_to_matrix(roll, pitch, 0.0)
    o = R[:, 2] * offset_z  # sensor origin in the level frame
    px = R[0, 0] * bx + R[0, 1] * by + o[0]
    py = R[1, 0] * bx + R[1, 1] * by + o[1]
    pz = R[2, 0] * bx + R[2, 1] * by + o[2]
    z_floor = o[2] - height
    keep = (pz >= z_floor + floor_margin) & (pz <= z_floor + wall_height)
    return px[keep], py[keep], o[:2].copy()
