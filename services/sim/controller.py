"""The vehicle's own low-level controller: hector_quadrotor's cascaded PID (thesis §3.5.1, Fig. 3.6).

  cmd (vx, vy, vz, yaw_rate), heading frame
      │  velocity loop (PID per axis, world frame)            -> desired acceleration a_d (m/s²)
      │  acceleration -> attitude (tilt limit) and thrust      -> roll_d, pitch_d, T
      │  attitude loop (P on roll/pitch; yaw rate passes)      -> body rate setpoint w_d (rad/s)
      │  rate loop (PI per body axis)                          -> torque tau = J alpha + w x J w
      ▼
  (T, tau_x, tau_y, tau_z) for the mixer (services/sim/vehicle.py)

The command frame: hector's cmd_vel is in the vehicle's *heading* frame ("base_stabilized"): x forward along
the nose projected on the horizontal plane, y left, z up (world up), i.e. the world frame rotated by yaw only.
Roll and pitch do not rotate the command: vz = 0.5 always climbs, tilted or not.

Tilting: the rotors push along body z, so a horizontal acceleration a_h needs the body z axis along
(a_x, a_y, g + a_z). With R = Rz(yaw) Ry(pitch) Rx(roll), body z in the heading frame is
(sin(pitch) cos(roll), -sin(roll), cos(pitch) cos(roll)), hence
  pitch_d = atan2(a_hx, g + a_z),   roll_d = asin(-a_hy / |a|):
accelerating forward pitches the nose down (pitch > 0), accelerating left rolls right-side up (roll < 0).
The tilt limit bounds |a_h| <= (g + a_z) tan(tilt_max); when it binds the velocity integrators hold
(anti-windup by conditional integration).

The loop runs at the physics rate, so `cascaded_pid` is compiled with numba (plain floats in, a tuple out);
CascadedController wraps it with its state for use outside the simulator.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadscout.common.geometry import GRAVITY
from quadscout.services.sim.params import ControllerGains
from quadscout.services.sim.vehicle import VehicleConstants

# index of each gain in the packed array (pack_gains)
GAIN_ORDER = (
    "vel_xy_p",
    "vel_xy_i",
    "vel_xy_d",
    "vel_z_p",
    "vel_z_i",
    "vel_z_d",
    "vel_i_band",
    "vel_i_limit",
    "acc_z_max",
    "att_p",
    "rate_max",
    "rate_rp_p",
    "rate_rp_i",
    "rate_yaw_p",
    "rate_yaw_i",
    "rate_i_limit",
    "tilt_max",
)


def pack_gains(g: ControllerGains) -> np.ndarray:
    """The gains as a float64 array in GAIN_ORDER."""
    return np.array([float(getattr(g, k)) for k in GAIN_ORDER], dtype=np.float64)


@numba.njit(cache=True, inline="always")
def _clamp(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


@numba.njit(cache=True)
def cascaded_pid(
    dt, cvx, cvy, cvz, cyaw_rate, R, vx, vy, vz, ax_m, ay_m, az_m, wx, wy, wz, gp, vp, integ, sp
):
    """One control step; returns (thrust N, tau_x, tau_y, tau_z N m), thrust within the vehicle's limits.

    dt: s. (cvx, cvy, cvz) m/s: commanded velocity in the heading frame; cyaw_rate rad/s.
    R: (3, 3) body->world rotation. (vx, vy, vz): world velocity m/s; (ax_m, ay_m, az_m): measured world
    acceleration m/s² (for the D terms); (wx, wy, wz): body rates rad/s.
    gp: pack_gains(); vp: VehicleConstants.packed(). State, updated in place: integ (6): the velocity (world
    x, y, z, m/s²) and rate (body x, y, z, rad/s²) integrators' contributions; sp (5): the setpoints
    (roll_d, pitch_d rad; p_d, q_d, r_d rad/s) for inspection.
    """
    vel_xy_p, vel_xy_i, vel_xy_d = gp[0], gp[1], gp[2]
    vel_z_p, vel_z_i, vel_z_d = gp[3], gp[4], gp[5]
    band, lim, acc_z_max = gp[6], gp[7], gp[8]
    att_p, rate_max = gp[9], gp[10]
    rate_rp_p, rate_rp_i, rate_yaw_p, rate_yaw_i, rate_i_limit = gp[11], gp[12], gp[13], gp[14], gp[15]
    tilt_max = gp[16]
    mass, jx, jy, jz = vp[0], vp[1], vp[2], vp[3]
    thrust_min, thrust_max = vp[10], vp[11]

    yaw = math.atan2(R[1, 0], R[0, 0])
    cy, sy = math.cos(yaw), math.sin(yaw)

    # --- velocity loop (world frame): a = Kp e + Ki int(e) - Kd a_measured ---------------------------------
    vdx = cy * cvx - sy * cvy
    vdy = sy * cvx + cy * cvy
    ex, ey, ez = vdx - vx, vdy - vy, cvz - vz
    ax = vel_xy_p * ex + integ[0] - vel_xy_d * ax_m
    ay = vel_xy_p * ey + integ[1] - vel_xy_d * ay_m
    az = vel_z_p * ez + integ[2] - vel_z_d * az_m
    az_c = _clamp(az, -acc_z_max, acc_z_max)
    az_tot = max(GRAVITY + az_c, 0.2 * GRAVITY)  # specific force wanted along world up
    # tilt limit -> bound on the horizontal acceleration: |a_h| <= (g + a_z) tan(tilt_max)
    ah_max = az_tot * math.tan(tilt_max)
    ah = math.sqrt(ax * ax + ay * ay)
    tilt_bound = ah > ah_max
    if tilt_bound:
        s = ah_max / ah
        ax, ay = ax * s, ay * s
    # integrate only near the setpoint and unsaturated (integral separation + conditional integration)
    if not tilt_bound:
        if abs(ex) < band:
            integ[0] = _clamp(integ[0] + vel_xy_i * ex * dt, -lim, lim)
        if abs(ey) < band:
            integ[1] = _clamp(integ[1] + vel_xy_i * ey * dt, -lim, lim)
    if az == az_c and abs(ez) < band:
        integ[2] = _clamp(integ[2] + vel_z_i * ez * dt, -lim, lim)

    # --- acceleration -> attitude setpoint and thrust --------------------------------------------------
    ahx = cy * ax + sy * ay  # heading frame
    ahy = -sy * ax + cy * ay
    norm = math.sqrt(ahx * ahx + ahy * ahy + az_tot * az_tot)
    pitch_d = math.atan2(ahx, az_tot)
    roll_d = math.asin(_clamp(-ahy / norm, -1.0, 1.0))
    # thrust: the wanted specific force projected on the actual body z axis (column 2 of R)
    thrust = _clamp(mass * (ax * R[0, 2] + ay * R[1, 2] + az_tot * R[2, 2]), thrust_min, thrust_max)

    # --- attitude loop: Euler-angle rates, then body rates (ZYX kinematics) ------------------------------
    pitch = -math.asin(_clamp(R[2, 0], -1.0, 1.0))
    roll = math.atan2(R[2, 1], R[2, 2])
    droll = _clamp(att_p * (roll_d - roll), -rate_max, rate_max)
    dpitch = _clamp(att_p * (pitch_d - pitch), -rate_max, rate_max)
    dyaw = cyaw_rate
    cr, sr = math.cos(roll), math.sin(roll)
    cp, spt = math.cos(pitch), math.sin(pitch)
    pd = droll - spt * dyaw  # p = roll' - sin(pitch) yaw'
    qd = cr * dpitch + sr * cp * dyaw  # q = cos(roll) pitch' + sin(roll) cos(pitch) yaw'
    rd = -sr * dpitch + cr * cp * dyaw  # r = -sin(roll) pitch' + cos(roll) cos(pitch) yaw'

    # --- rate loop (PI per body axis), then torque = J alpha + w x (J w) ----------------------------------
    ep, eq, er = pd - wx, qd - wy, rd - wz
    integ[3] = _clamp(integ[3] + rate_rp_i * ep * dt, -rate_i_limit, rate_i_limit)
    integ[4] = _clamp(integ[4] + rate_rp_i * eq * dt, -rate_i_limit, rate_i_limit)
    integ[5] = _clamp(integ[5] + rate_yaw_i * er * dt, -rate_i_limit, rate_i_limit)
    alx = rate_rp_p * ep + integ[3]
    aly = rate_rp_p * eq + integ[4]
    alz = rate_yaw_p * er + integ[5]
    tx = jx * alx + (wy * jz * wz - wz * jy * wy)
    ty = jy * aly + (wz * jx * wx - wx * jz * wz)
    tz = jz * alz + (wx * jy * wy - wy * jx * wx)

    sp[0], sp[1], sp[2], sp[3], sp[4] = roll_d, pitch_d, pd, qd, rd
    return thrust, tx, ty, tz


class CascadedController:
    """The controller with its state, for use on its own (the simulator calls cascaded_pid directly)."""

    def __init__(self, vc: VehicleConstants, gains: ControllerGains):
        self.gp = pack_gains(gains)
        self.vp = vc.packed()
        self.integ = np.zeros(6)
        self.sp = np.zeros(5)

    def reset(self) -> None:
        """Clear the integrators (on arm and disarm)."""
        self.integ[:] = 0.0
        self.sp[:] = 0.0

    @property
    def attitude_setpoint(self) -> tuple[float, float]:
        """(roll_d, pitch_d) rad of the last step."""
        return float(self.sp[0]), float(self.sp[1])

    def update(self, dt: float, cmd, R: np.ndarray, vel, acc, w_body) -> tuple[float, float, float, float]:
        """cmd (vx, vy, vz, yaw_rate) heading frame; R (3, 3) body->world; vel, acc world; w_body body rates.
        Returns (thrust N, tau_x, tau_y, tau_z N m)."""
        return cascaded_pid(
            float(dt),
            float(cmd[0]),
            float(cmd[1]),
            float(cmd[2]),
            float(cmd[3]),
            np.ascontiguousarray(R, dtype=np.float64),
            float(vel[0]),
            float(vel[1]),
            float(vel[2]),
            float(acc[0]),
            float(acc[1]),
            float(acc[2]),
            float(w_body[0]),
            float(w_body[1]),
            float(w_body[2]),
            self.gp,
            self.vp,
            self.integ,
            self.sp,
        )
