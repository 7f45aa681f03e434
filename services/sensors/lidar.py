"""Hokuyo UTM-30LX emulation: 1081 beams over 270° in the vehicle's tilted body frame.

Beam i leaves the laser origin (body position + R·mount) along
    d_i = R · (cos θ_i, sin θ_i, 0),   θ_i = angle_min + i·angle_increment,  angle_min = -fov/2,
R = the body→world rotation of the vehicle's quaternion, so the scan plane tilts with the vehicle: pitched
forward, the front beams dip to the floor (z = 0) and the rear beams rise, possibly over a 2.5 m wall.
The range read is the first hit plus N(0, sigma²) noise; no hit within range_max reads range_max; a hit
nearer than range_min reads 0 (the driver's "invalid", which consumers drop).

Angles are counter-clockwise in body FLU as in the LaserScan message (frame "laser" ≈ body). The hector
quadrotor mounts the UTM-30LX upside down (roll π) 0.097 m under base_link; its driver's flipped angle order
is equivalent to this upright one, so only the offset is modelled. The scan is taken instantaneously at the
stamp (a real sweep takes 25 ms; at 1 m/s that is 2.5 cm of motion, below the noise of the mapper).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quadscout.common.config import VehicleParams
from quadscout.common.geometry import quat_to_matrix
from quadscout.services.sensors.params import LidarParams


@dataclass
class Scan:
    """One scan: ranges (m, float32) at angle_min + i·angle_increment (rad, body FLU)."""

    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray


class Lidar:
    """A scanning laser over a ray caster (services/sensors/raycast.py)."""

    def __init__(self, raycaster, params: LidarParams | None = None, mount: Sequence[float] | None = None):
        """`mount`: the sensor's position in the body frame (m); default the vehicle's (lidar_mount)."""
        self.params = params or LidarParams()
        p = self.params
        self.raycaster = raycaster
        self.angle_min = -0.5 * p.fov
        self.angle_increment = p.fov / (p.n_beams - 1)
        th = self.angle_min + self.angle_increment * np.arange(p.n_beams)
        self._dirs_body = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)
        self._mount = np.asarray(VehicleParams().lidar_mount if mount is None else mount, dtype=float).reshape(3)

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.params.n_beams)

    def true_ranges(self, position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
        """Noise-free distance (m) of each beam to the first surface; np.inf where nothing within range_max.
        position = body origin (world, m); quaternion (x, y, z, w) body→world."""
        R = quat_to_matrix(quaternion)
        origin = np.asarray(position, dtype=float) + R @ self._mount
        dirs = self._dirs_body @ R.T
        return self.raycaster.cast(origin, dirs, self.params.range_max)

    def scan(self, position: np.ndarray, quaternion: np.ndarray, rng: np.random.Generator) -> Scan:
        """One noisy scan from the vehicle pose (position world m, quaternion x y z w body→world)."""
        p = self.params
        t = self.true_ranges(position, quaternion)
        hit = np.isfinite(t)
        r = np.full(t.shape, p.range_max)
        if p.sigma > 0:
            noise = rng.standard_normal(t.shape[0]) * p.sigma  # drawn for every beam: same seed, same stream
            r[hit] = t[hit] + noise[hit]
        else:
            r[hit] = t[hit]
        r[hit] = np.minimum(r[hit], p.range_max)
        r[hit & (r < p.range_min)] = 0.0
        return Scan(self.angle_min, self.angle_increment, p.range_min, p.range_max, r.astype(np.float32))
