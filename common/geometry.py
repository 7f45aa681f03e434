"""Frames, rotations and angles: the one place for these conventions.

Frames (ARCHITECTURE.md): world is ENU (x east, y north, z up, metres); the map frame is the
world frame. Body is FLU (x forward, y left, z up). Yaw is counter-clockwise from +x.
Euler angles are roll (about x), pitch (about y), yaw (about z), applied as R = Rz(yaw) Ry(pitch) Rx(roll),
so R maps body vectors into the world: v_world = R @ v_body.
Quaternions are (x, y, z, w), the order pybullet uses.
"""

from __future__ import annotations

import math

import numpy as np

GRAVITY = 9.80665  # m/s², standard gravity; the one value every module uses


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (rad) or array of angles into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi if isinstance(a, np.ndarray) else (
        (a + math.pi) % (2.0 * math.pi) - math.pi
    )


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3x3 body→world rotation R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of rpy_to_matrix (rad); pitch in [-pi/2, pi/2]."""
    pitch = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


def quat_to_matrix(q: np.ndarray | tuple[float, float, float, float]) -> np.ndarray:
    """3x3 body→world rotation from a unit quaternion (x, y, z, w)."""
    x, y, z, w = q.tolist() if isinstance(q, np.ndarray) else (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_to_rpy(q: np.ndarray | tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad from a quaternion (x, y, z, w)."""
    return matrix_to_rpy(quat_to_matrix(q))


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion (x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def compose_se2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose composition a ⊕ b of (x, y, theta): b expressed in a's frame, returned in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])])


def relative_se2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The motion from pose a to pose b, in a's frame: a^-1 ⊕ b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2])])
