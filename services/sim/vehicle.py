"""The vehicle model: the hector quadrotor's physical constants (the one place for them) and its actuators.

Constants come from the thesis §3.2 (hector_quadrotor, Meyer et al. 2012): mass, inertia and the drag
coefficients of eqs. 3.33–3.34. What the thesis does not give (motor lag, rotor geometry, yaw-moment ratio,
collision envelope) is chosen here to match a ~0.5 m, 1.5 kg quadrotor and is listed in docs/sim.md.

Rotor layout: "+" configuration in the body frame (FLU), arm length L:
  motor 0 front (+x), motor 1 left (+y), motor 2 back (-x), motor 3 right (-y).
Motors 0 and 2 spin clockwise seen from above (reaction torque +z), 1 and 3 counter-clockwise (-z).
Each motor i produces thrust f_i >= 0 along body +z, so (body frame)
  T   = f0 + f1 + f2 + f3
  tau_x = L (f1 - f3)                       (roll: left motor up -> roll right-side-down, +x)
  tau_y = L (f2 - f0)                       (pitch: back motor up -> nose down, +y in FLU)
  tau_z = k_m (f0 - f1 + f2 - f3)
Motors are first-order lags: df/dt = (f_cmd - f) / tau_motor (the electrical/rotor dynamics of eq. 3.38
reduced to their dominant time constant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np


@dataclass(frozen=True)
class VehicleConstants:
    """Physical constants of the simulated quadrotor (SI units, body frame FLU)."""

    mass: float = 1.477  # kg, thesis §3.2 / hector_quadrotor
    inertia: tuple[float, float, float] = (0.01152, 0.01152, 0.0218)  # kg m², diag(Ixx, Iyy, Izz)
    # eq. 3.33: F_d = -C_dF |v_b| v_b, body frame; hector's C_wxy, C_wxy, C_wz  (N / (m/s)²)
    drag_force: tuple[float, float, float] = (0.12, 0.12, 0.1)
    # eq. 3.34: M_d = -C_dM |w_b| w_b, body frame; hector's C_mxy, C_mxy, C_mz  (N m / (rad/s)²)
    drag_moment: tuple[float, float, float] = (0.0742, 0.0742, 0.0506)
    thrust_min: float = 0.0  # N, total of the four rotors
    thrust_max: float = 30.0  # N, total of the four rotors (hover needs m g = 14.5 N)
    motor_time_constant: float = 0.03  # s, first-order lag of each rotor's thrust
    arm_length: float = 0.215  # m, rotor axis to centre of mass (hector's rotors sit ~0.22 m out)
    yaw_moment_ratio: float = 0.016  # m, k_m: rotor reaction torque per newton of thrust
    # collision envelope: a box around frame and rotors, ~0.5 m across and ~0.2 m tall
    collision_half_extents: tuple[float, float, float] = (0.25, 0.25, 0.1)  # m

    @property
    def motor_thrust_max(self) -> float:
        """N, one rotor."""
        return self.thrust_max / 4.0

    def packed(self) -> np.ndarray:
        """The constants as a float64 array in the order of VEHICLE_ORDER (for the compiled step)."""
        vals = {
            "mass": self.mass,
            "jx": self.inertia[0],
            "jy": self.inertia[1],
            "jz": self.inertia[2],
            "cfx": self.drag_force[0],
            "cfy": self.drag_force[1],
            "cfz": self.drag_force[2],
            "cmx": self.drag_moment[0],
            "cmy": self.drag_moment[1],
            "cmz": self.drag_moment[2],
            "thrust_min": self.thrust_min,
            "thrust_max": self.thrust_max,
            "arm_length": self.arm_length,
            "yaw_moment_ratio": self.yaw_moment_ratio,
        }
        return np.array([vals[k] for k in VEHICLE_ORDER], dtype=np.float64)


# index of each constant in VehicleConstants.packed()
VEHICLE_ORDER = (
    "mass",
    "jx",
    "jy",
    "jz",
    "cfx",
    "cfy",
    "cfz",
    "cmx",
    "cmy",
    "cmz",
    "thrust_min",
    "thrust_max",
    "arm_length",
    "yaw_moment_ratio",
)


HECTOR = VehicleConstants()


def motor_lag_gain(vc: VehicleConstants, dt: float) -> float:
    """The exact discrete first-order-lag gain for a step dt (s): f += gain (f_cmd - f)."""
    return 1.0 - math.exp(-dt / vc.motor_time_constant)


# The functions below run at the physics rate inside the compiled step (services/sim/simulation.py); they take
# plain floats so that numba inlines them.


@numba.njit(cache=True)
def mix(thrust: float, tx: float, ty: float, tz: float, fmax: float, L: float, km: float):
    """Motor thrust commands (N, each in [0, fmax]) for a total thrust (N) and body torques (N m).

    The inverse of the layout above. When a motor would saturate, the yaw torque is given up first (scaled
    down until the thrust + roll/pitch part fits), as real mixers do; then each motor is clipped.
    """
    base = 0.25 * thrust
    a0 = -ty / (2.0 * L)  # front/back pair: pitch
    a1 = tx / (2.0 * L)  # left/right pair: roll
    y = tz / (4.0 * km)
    lo = min(base - abs(a0), base - abs(a1))
    hi = max(base + abs(a0), base + abs(a1))
    room = max(0.0, min(lo, fmax - hi))  # yaw headroom every motor still has
    if abs(y) > room:
        y = math.copysign(room, y)
    f0 = min(max(base + a0 + y, 0.0), fmax)
    f1 = min(max(base + a1 - y, 0.0), fmax)
    f2 = min(max(base - a0 + y, 0.0), fmax)
    f3 = min(max(base - a1 - y, 0.0), fmax)
    return f0, f1, f2, f3


@numba.njit(cache=True)
def rotor_wrench(f0: float, f1: float, f2: float, f3: float, L: float, km: float):
    """(T, tau_x, tau_y, tau_z), body frame, from the four rotor thrusts (N): the layout above."""
    return f0 + f1 + f2 + f3, L * (f1 - f3), L * (f2 - f0), km * (f0 - f1 + f2 - f3)


@numba.njit(cache=True)
def drag_body(vbx, vby, vbz, wbx, wby, wbz, cfx, cfy, cfz, cmx, cmy, cmz):
    """Aerodynamic drag force (N) and moment (N m), body frame, eqs. 3.33–3.34.

    vb: air-relative velocity in the body frame (m/s), wb: body angular rate (rad/s).
    F_d = -C_dF |v_b| v_b, M_d = -C_dM |w_b| w_b: the drag opposes the motion (the thesis writes eq. 3.34
    without the sign); |.| is the Euclidean norm, C diagonal.
    """
    sv = math.sqrt(vbx * vbx + vby * vby + vbz * vbz)
    sw = math.sqrt(wbx * wbx + wby * wby + wbz * wbz)
    return (
        -cfx * sv * vbx,
        -cfy * sv * vby,
        -cfz * sv * vbz,
        -cmx * sw * wbx,
        -cmy * sw * wby,
        -cmz * sw * wbz,
    )
