"""All four sensor models over one world, with their own seeded generators and their sampling schedule.

Each model draws from its own numpy Generator spawned from one SeedSequence(seed), so the streams are
independent of each other and of the order in which the service calls them: the same seed and the same truth
give the same readings. `due(t)` says which sensors are due at sim time t (s): sensor k with rate f fires at
t = n/f, n = 0, 1, ... (drift-free; a late call fires once, then catches up to the grid).
"""

from __future__ import annotations

import math

import numpy as np

from quadscout.common.config import VehicleParams
from quadscout.common.world import World
from quadscout.services.sensors.imu import Imu, ImuSample
from quadscout.services.sensors.lidar import Lidar, Scan
from quadscout.services.sensors.params import SensorsParams
from quadscout.services.sensors.raycast import PybulletRaycaster, Raycaster
from quadscout.services.sensors.sonar import Sonar, SonarReading
from quadscout.services.sensors.uwb import Uwb, UwbReading, anchor_table

SENSORS = ("imu", "scan", "sonar", "uwb")
QUATERNION_TOLERANCE = 1e-3  # |‖q‖ − 1| above this is not a rotation: the truth sample is refused


def check_truth(position: np.ndarray, quaternion: np.ndarray, tol: float = QUATERNION_TOLERANCE) -> None:
    """Raise ValueError unless position is 3 finite metres and quaternion (x, y, z, w) is unit within tol.

    The codec already refuses NaN and inf; what it cannot know is that the quaternion is a rotation.
    Plain floats, not numpy: this runs on every truth sample (≈ 2 µs instead of 100).
    """
    p = position.tolist() if isinstance(position, np.ndarray) else list(position)
    q = quaternion.tolist() if isinstance(quaternion, np.ndarray) else list(quaternion)
    if len(p) != 3 or not all(math.isfinite(v) for v in p):
        raise ValueError(f"position: expected 3 finite values, got {p!r}")
    if len(q) != 4 or not all(math.isfinite(v) for v in q):
        raise ValueError(f"orientation: expected 4 finite values, got {q!r}")
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if abs(n - 1.0) > tol:
        raise ValueError(f"orientation: quaternion norm {n:.6g} is not 1 (tolerance {tol})")


class SensorSuite:
    def __init__(self, world: World, params: SensorsParams | None = None, seed: int = 0,
                 vehicle: VehicleParams | None = None):
        self.params = params or SensorsParams()
        v = vehicle or VehicleParams()
        p = self.params
        self.world = world
        self.raycaster = Raycaster(world) if p.raycaster == "numba" else PybulletRaycaster(world)
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed + p.seed_offset).spawn(4)]
        self.rng = dict(zip(SENSORS, rngs, strict=True))
        self.lidar = Lidar(self.raycaster, p.lidar, v.lidar_mount)
        self.imu_model = Imu(self.rng["imu"], p.imu)
        self.sonar_model = Sonar(self.raycaster, p.sonar, v.sonar_mount)
        self.uwb_model = Uwb(world, self.raycaster, p.uwb, v.uwb_mount)
        self.rates = {"imu": p.imu.rate, "scan": p.lidar.rate, "sonar": p.sonar.rate, "uwb": p.uwb.rate}
        self._next = {k: 0 for k in SENSORS}  # index n of the next due instant n / rate
        self._last_imu_t: float | None = None

    def due(self, t: float) -> list[str]:
        """The sensors due at sim time t (s), in the order imu, scan, sonar, uwb; marks them done."""
        out = []
        for k in SENSORS:
            f = self.rates[k]
            n = self._next[k]
            if t + 1e-9 >= n / f:
                out.append(k)
                self._next[k] = max(n + 1, math.floor(t * f + 1e-9) + 1)
        return out

    def scan(self, position: np.ndarray, quaternion: np.ndarray) -> Scan:
        return self.lidar.scan(position, quaternion, self.rng["scan"])

    def imu(
        self, t: float, acceleration_world: np.ndarray, angular_rate_body: np.ndarray, quaternion: np.ndarray
    ) -> ImuSample:
        """An IMU sample at sim time t (s); dt is the time since the previous one (1/rate for the first)."""
        dt = (
            1.0 / self.rates["imu"]
            if self._last_imu_t is None or t <= self._last_imu_t
            else t - self._last_imu_t
        )
        self._last_imu_t = t
        return self.imu_model.sample(acceleration_world, angular_rate_body, quaternion, dt)

    def sonar(self, position: np.ndarray, quaternion: np.ndarray) -> SonarReading:
        return self.sonar_model.measure(position, quaternion, self.rng["sonar"])

    def uwb(self, position: np.ndarray, quaternion: np.ndarray) -> UwbReading:
        return self.uwb_model.measure(position, quaternion, self.rng["uwb"])

    def anchors(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids int32 (N,), positions (N, 3) world m) for the latched sensor/uwb_anchors message."""
        return anchor_table(self.world)
