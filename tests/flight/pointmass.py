"""A point-mass quadrotor for closed-loop tests: velocity commands followed with a first-order lag.

Not pybullet: x, y, z, yaw integrated at dt; the commanded yaw-only-body velocity is rotated into the world
and the world velocity relaxes to it with time constant tau, bounded by a maximum acceleration. Unarmed it
falls to (and stays on) the floor.
"""

from __future__ import annotations

import math

import numpy as np


class PointMass:
    def __init__(self, x=0.0, y=0.0, z=0.0, yaw=0.0, tau=0.3, max_accel=3.0, yaw_tau=0.15):
        self.pos = np.array([x, y, z], dtype=float)
        self.vel = np.zeros(3)
        self.yaw = yaw
        self.yaw_rate = 0.0
        self.tau, self.max_accel, self.yaw_tau = tau, max_accel, yaw_tau

    def step(self, cmd, armed: bool, dt: float) -> None:
        if armed:
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            target = np.array([c * cmd.vx - s * cmd.vy, s * cmd.vx + c * cmd.vy, cmd.vz])
            acc = (target - self.vel) / self.tau
            n = np.linalg.norm(acc)
            if n > self.max_accel:
                acc *= self.max_accel / n
            self.vel += acc * dt
            self.yaw_rate += (cmd.yaw_rate - self.yaw_rate) / self.yaw_tau * dt
        else:
            self.vel[:2] = 0.0
            self.vel[2] = -1.0 if self.pos[2] > 0 else 0.0
            self.yaw_rate = 0.0
        self.pos += self.vel * dt
        if self.pos[2] < 0.0:
            self.pos[2] = 0.0
            self.vel[2] = max(self.vel[2], 0.0)
        self.yaw = (self.yaw + self.yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi


SONAR_MIN, SONAR_MAX = 0.1524, 6.45  # the sensors' sonar (services/sensors/params.py SonarParams)


def sonar_range(z: float, ground: float = 0.0) -> float:
    """What the down-looking sonar reads over a surface `ground` m high with the point mass at z (m; z = 0 is
    standing on the floor, the sonar then 5 cm over it): clipped to the sensor's span."""
    return min(max(z - ground + 0.05, SONAR_MIN), SONAR_MAX)

