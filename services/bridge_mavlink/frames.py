"""Frame conversions between quadscout (world ENU, body FLU) and MAVLink (local NED, body FRD).

MAVLink autopilots (PX4, ArduPilot) use a local NED world frame (x north, y east, z down) and an FRD body
frame (x forward, y right, z down). We use ENU / FLU (common/geometry.py). The two changes of basis are

    ENU ← NED:  T = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]     (x_e, y_n, z_u) = (y_ned, x_ned, −z_ned)
    FLU ← FRD:  F = diag(1, −1, −1)                         (x_f, y_l, z_u) = (x_frd, −y_frd, −z_frd)

Both are their own inverse. An attitude R_ned (FRD → NED, R = Rz(ψ) Ry(θ) Rx(φ)) becomes
R_enu = T · R_ned · F, whose Euler angles are

    roll_flu = φ,   pitch_flu = −θ,   yaw_enu = π/2 − ψ          (yaw counter-clockwise from east)

(checked numerically in tests/bridge/test_bridge_frames.py). Angular rates and specific force are body
vectors: FLU = F · FRD. A yaw rate turns sign (counter-clockwise positive ↔ clockwise positive).

The autopilot's local NED origin and north are not our map's: `LocalToWorld` places the autopilot's local
frame in our world frame (an SE(2) offset plus altitude), world = Rz(yaw0) · (T · p_ned) + t0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadscout.common.geometry import wrap_angle

T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
F_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def ned_to_enu(v: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """A world vector (position, velocity) from NED to ENU (also ENU → NED: the map is an involution)."""
    x, y, z = v
    return np.array([y, x, -z], dtype=float)


enu_to_ned = ned_to_enu


def frd_to_flu(v: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """A body vector (angular rate, specific force, velocity) from FRD to FLU (and back)."""
    x, y, z = v
    return np.array([x, -y, -z], dtype=float)


flu_to_frd = frd_to_flu


def attitude_ned_to_enu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Euler angles of an FRD-body/NED attitude → FLU-body/ENU angles (rad); yaw wrapped to (−π, π]."""
    return float(roll), float(-pitch), float(wrap_angle(math.pi / 2 - yaw))


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading counter-clockwise from east → clockwise from north (rad), wrapped."""
    return float(wrap_angle(math.pi / 2 - yaw_enu))


@dataclass(frozen=True)
class LocalToWorld:
    """Where the autopilot's local NED frame sits in our world: translation (m) and yaw (rad) of its ENU axes."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0

    def position(self, p_ned: np.ndarray | tuple[float, float, float]) -> np.ndarray:
        e = ned_to_enu(p_ned)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([self.x + c * e[0] - s * e[1], self.y + s * e[0] + c * e[1], self.z + e[2]])

    def velocity(self, v_ned: np.ndarray | tuple[float, float, float]) -> np.ndarray:
        e = ned_to_enu(v_ned)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([c * e[0] - s * e[1], s * e[0] + c * e[1], e[2]])

    def heading(self, yaw_ned: float) -> float:
        """Autopilot heading (clockwise from north) → yaw in our world (counter-clockwise from world +x)."""
        return float(wrap_angle(math.pi / 2 - yaw_ned + self.yaw))


def body_velocity_to_frd(vx: float, vy: float, vz: float, yaw_rate: float) -> tuple[float, float, float, float]:
    """A heading-frame FLU velocity (m/s) and CCW yaw rate (rad/s) → the FRD heading frame of MAV_FRAME_BODY_OFFSET_NED.

    MAV_FRAME_BODY_OFFSET_NED velocities are in the vehicle's *heading* frame (rotated by yaw only, z down) on
    both PX4 and ArduPilot: the frame our cmd/vel "body" uses, with y and z flipped.
    """
    return float(vx), float(-vy), float(-vz), float(-yaw_rate)


def world_velocity_to_heading_frame(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    """A world ENU horizontal velocity → our FLU heading frame, given the vehicle's world yaw (rad)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy
