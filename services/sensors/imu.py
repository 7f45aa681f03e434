"""MEMS IMU + AHRS emulation from ground truth.

Specific force and angular rate in body FLU (what an accelerometer and a gyro measure):
    f_b = Rᵀ (a_w − g_w),  g_w = (0, 0, −g)   → at rest f_b = (0, 0, +g)
    ω_m = ω_b + b_g + n_g,   f_m = f_b + b_a + n_a
White noise from the continuous density N (unit/√Hz): σ_d = N / √dt. Biases as first-order Gauss–Markov
processes (the RotorS/PX4 Gazebo IMU plugin's model), started at a turn-on bias ~ N(0, σ_on²):
    b_{k+1} = φ b_k + σ_b,d w_k,   φ = exp(−dt/τ),   σ_b,d = √(−σ_rw² τ / 2 · (φ² − 1))
so over minutes the bias wanders like a random walk of density σ_rw, and stays bounded over hours.
Default figures: Analog Devices ADIS16448 datasheet values as used by RotorS (gyro 0.0003394 rad/s/√Hz,
bias walk 3.8785e-5 rad/s²/√Hz, τ 1000 s, turn-on 0.0087 rad/s; accel 0.004 m/s²/√Hz, walk 0.006 m/s³/√Hz,
τ 300 s, turn-on 0.1962 m/s²).

Attitude like an AHRS (e.g. a VectorNav VN-100 or hector_imu_attitude_to_tf's input): roll and pitch are
referenced to gravity, so their error is bounded: Gauss–Markov with σ = attitude_sigma (0.3°), τ = 5 s;
yaw is gyro-integrated without a magnetometer indoors, so it drifts: a constant rate drawn at switch-on
(σ 1°/min) plus an angle random walk (0.1°/√s); all three get white noise attitude_noise per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadscout.common.geometry import GRAVITY, matrix_to_rpy, quat_to_matrix, wrap_angle
from quadscout.services.sensors.params import ImuParams


@dataclass
class ImuSample:
    """One IMU sample: body FLU specific force (m/s²), angular rate (rad/s); AHRS roll, pitch, yaw (rad)."""

    specific_force: np.ndarray
    angular_rate: np.ndarray
    roll: float
    pitch: float
    yaw: float


def gauss_markov_factors(dt: float, tau: float, walk: float) -> tuple[float, float]:
    """(φ, σ_b,d) of the discrete Gauss–Markov bias step over dt (s) (module docstring)."""
    phi = math.exp(-dt / tau)
    return phi, math.sqrt(max(-walk * walk * tau / 2.0 * (phi * phi - 1.0), 0.0))


class Imu:
    """A stateful IMU: call `sample` at its rate with the truth at that instant."""

    def __init__(self, rng: np.random.Generator, params: ImuParams | None = None):
        self.params = params or ImuParams()
        p = self.params
        self.rng = rng
        self.gyro_bias = rng.standard_normal(3) * p.gyro_turn_on_bias_sigma
        self.accel_bias = rng.standard_normal(3) * p.accel_turn_on_bias_sigma
        # AHRS errors: roll, pitch (bounded); yaw (drifting)
        self.att_err = rng.standard_normal(2) * p.attitude_sigma
        self.yaw_drift_rate = float(rng.standard_normal() * p.yaw_drift_rate_sigma)
        self.yaw_err = 0.0
        self._dt = -1.0
        self._scale = np.zeros(18)  # per-draw std of the 18 normals of one sample, for self._dt
        self._phi = (0.0, 0.0, 0.0)  # gyro bias, accel bias, AHRS roll/pitch decay over self._dt

    def _factors(self, dt: float) -> None:
        """The noise stds and decays for a sample interval dt: computed once, as the rate is fixed."""
        p = self.params
        g_phi, g_sd = gauss_markov_factors(dt, p.gyro_bias_tau, p.gyro_bias_random_walk)
        a_phi, a_sd = gauss_markov_factors(dt, p.accel_bias_tau, p.accel_bias_random_walk)
        att_phi = math.exp(-dt / p.attitude_tau) if p.attitude_sigma > 0 else 0.0
        sq = 1.0 / math.sqrt(dt)
        # draws: gyro bias 3, accel bias 3, gyro noise 3, accel noise 3, AHRS roll/pitch 2, yaw walk 1, white 3
        self._scale = np.array([g_sd] * 3 + [a_sd] * 3 + [p.gyro_noise_density * sq] * 3
                               + [p.accel_noise_density * sq] * 3
                               + [p.attitude_sigma * math.sqrt(1 - att_phi * att_phi)] * 2
                               + [p.yaw_random_walk * math.sqrt(dt)] + [p.attitude_noise] * 3)
        self._phi = (g_phi, a_phi, att_phi)
        self._dt = dt

    def sample(
        self, acceleration_world: np.ndarray, angular_rate_body: np.ndarray, quaternion: np.ndarray, dt: float
    ) -> ImuSample:
        """A reading from the true linear acceleration (world, m/s², without gravity), angular rate (body,
        rad/s) and attitude (quaternion x y z w, body→world); dt (s) = time since the previous sample."""
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        if dt != self._dt:
            self._factors(dt)
        R = quat_to_matrix(quaternion)
        a = np.asarray(acceleration_world, dtype=float).reshape(3)
        f_b = R.T @ (a - np.array([0.0, 0.0, -GRAVITY]))
        w_b = np.asarray(angular_rate_body, dtype=float).reshape(3)

        # all the sample's randomness in one draw (numpy's per-call cost dominated the model)
        n = self.rng.standard_normal(18) * self._scale
        g_phi, a_phi, att_phi = self._phi
        self.gyro_bias = g_phi * self.gyro_bias + n[0:3]
        self.accel_bias = a_phi * self.accel_bias + n[3:6]
        gyro = w_b + self.gyro_bias + n[6:9]
        acc = f_b + self.accel_bias + n[9:12]

        # AHRS: roll and pitch errors bounded (Gauss–Markov), yaw drifting (constant rate + random walk)
        self.att_err = att_phi * self.att_err + n[12:14]
        self.yaw_err += self.yaw_drift_rate * dt + float(n[14])
        roll, pitch, yaw = matrix_to_rpy(R)
        return ImuSample(
            specific_force=acc,
            angular_rate=gyro,
            roll=float(wrap_angle(roll + self.att_err[0] + n[15])),
            pitch=float(pitch + self.att_err[1] + n[16]),
            yaw=float(wrap_angle(yaw + self.yaw_err + n[17])),
        )
