"""Down-looking sonar: a MaxBotix LV-MaxSonar-EZ4 (MB1040) under the body.

Datasheet: 20 Hz readings, 6 in (0.1524 m) to 254 in (6.45 m), 1 inch resolution; targets nearer than
6 in read 6 in; with no echo the sensor reads its maximum. The EZ4 has the narrowest beam of the EZ line;
we model it as a cone of full angle `field_of_view` (20°) around −z_body, sampled by its axis and
`cone_rays` rays on the rim, and read the nearest echo among them (a sonar reports the first echo). The cone
tilts with the vehicle: over a flat floor at height h and tilt φ the axis reads h/cos φ until the rim's near
side (h/cos(φ − fov/2)) is shorter; over an obstacle the top of the obstacle is read.
    r = quantise(min_k t_k + N(0, σ²)),  clipped to [min_range, max_range]

Sound reflects specularly off smooth surfaces (its wavelength, 8 mm at 42 kHz, is long against their
roughness): a plane echoes back to the transducer only when met near its normal, while corners, where a face
meets the floor, send it back from any angle (Kuc & Siegel 1987, "Physically based simulation model for
acoustic sensor robot navigation"; Leonard & Durrant-Whyte 1992, "Directed Sonar Sensing for Mobile Robot
Navigation"). A downward cone meets the floor and furniture tops near their normal and a desk's side or a wall
at grazing incidence: a ray that ends on a vertical face has no echo of its own (the face-floor corner returns
it at about the floor's range, which the cone's other rays read anyway). `side_echoes = true` counts every
face, the harsher model the estimator's tests fly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quadscout.common.config import VehicleParams
from quadscout.common.geometry import quat_to_matrix
from quadscout.services.sensors.params import SonarParams

_PROBE_BACK = 0.02  # m: see Sonar._on_vertical_face


@dataclass
class SonarReading:
    """A range (m) along the sensor axis (down), with the sensor's limits; field_of_view = full cone (rad)."""

    range: float
    min_range: float
    max_range: float
    field_of_view: float


class Sonar:
    def __init__(self, raycaster, params: SonarParams | None = None, mount: Sequence[float] | None = None):
        """`mount`: the sensor's position in the body frame (m); default the vehicle's (sonar_mount)."""
        self.params = params or SonarParams()
        p = self.params
        self.raycaster = raycaster
        half = 0.5 * p.field_of_view
        dirs = [np.array([0.0, 0.0, -1.0])]
        for k in range(p.cone_rays if half > 0 else 0):
            a = 2 * np.pi * k / p.cone_rays
            dirs.append(np.array([np.sin(half) * np.cos(a), np.sin(half) * np.sin(a), -np.cos(half)]))
        self._dirs_body = np.array(dirs)
        self._mount = np.asarray(VehicleParams().sonar_mount if mount is None else mount, dtype=float).reshape(3)

    def true_range(self, position: np.ndarray, quaternion: np.ndarray) -> float:
        """Noise-free nearest echo (m) in the cone; np.inf when nothing within max_range."""
        R = quat_to_matrix(quaternion)
        origin = np.asarray(position, dtype=float) + R @ self._mount
        dirs = self._dirs_body @ R.T
        t = self.raycaster.cast(origin, dirs, self.params.max_range)
        if not self.params.side_echoes:
            t = np.where(self._on_vertical_face(origin, dirs, t), np.inf, t)
        return float(np.min(t))

    def _on_vertical_face(self, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Which rays' hits lie on a vertical face: a short probe straight down from just before the hit (2 cm
        back along the ray) meets nothing within 4 cm there, where it would meet a horizontal surface under
        the hit point at once. A hit within 2 cm of the floor is the face-floor corner, which echoes. (The
        caster returns np.inf for no hit.)"""
        out = np.zeros(t.shape, dtype=bool)
        down = np.array([[0.0, 0.0, -1.0]])
        # a hit at z = 0 is the floor's (the common case: nothing to probe)
        hit_z = origin[2] + np.where(np.isfinite(t), t, 0.0) * dirs[:, 2]
        for k in np.flatnonzero(np.isfinite(t) & (np.abs(hit_z) > 1e-9)):
            probe = origin + (t[k] - _PROBE_BACK) * dirs[k]
            out[k] = not np.isfinite(self.raycaster.cast(probe, down, 2.0 * _PROBE_BACK)[0])
        return out

    def measure(self, position: np.ndarray, quaternion: np.ndarray, rng: np.random.Generator) -> SonarReading:
        """A reading from the vehicle pose (world m; quaternion x y z w, body→world)."""
        p = self.params
        t = self.true_range(position, quaternion)
        noise = (
            float(rng.standard_normal()) * p.sigma
        )  # always drawn: the stream does not depend on the scene
        if np.isfinite(t):
            r = t + noise
            if p.resolution > 0:
                r = round(r / p.resolution) * p.resolution
            r = min(max(r, p.min_range), p.max_range)
        else:
            r = p.max_range
        return SonarReading(float(r), p.min_range, p.max_range, p.field_of_view)
