"""Synthetic flights for the estimator's tests and benchmark.

A smooth 2D path (a Lissajous figure that starts from rest) at 0.5 m altitude with a smoothly varying yaw.
The IMU signals are derived exactly from it for a thrust-only quadrotor (body z along the specific force, so
the specific force in the body is [0, 0, |a + g e_z|]); angular rates from R^T dR/dt. Then:
  IMU 200 Hz: white noise of the given densities (per-sample std = density * sqrt(rate)), a constant gyro bias,
    an accelerometer bias that starts at ``accel_bias`` and wanders as the sensors service's does (Gauss-Markov,
    services/sensors/params.py ImuParams: 0.006 m/s^3/sqrt(Hz), tau 300 s; its own random stream);
    AHRS roll/pitch = truth + a first-order Gauss-Markov error (the tilt error of a real AHRS), AHRS yaw =
    truth + an offset that starts at ``ahrs_yaw_offset`` and drifts at ``ahrs_yaw_drift`` (as the sensors
    service's AHRS: referenced where it was switched on, drifting slowly without a magnetometer).
  UWB 10 Hz: ranges from the tag (0.1 m above the body origin) to 6 anchors, sigma 0.1 m; with nlos=True, positive NLOS biases behind an "obstacle"
    for two anchors and random gross outliers.
  sonar 20 Hz (mounted 0.05 m below the origin): range along body -z to the ground, with a 0.2 m high box on the floor under part of the path.
  slam/pose 40 Hz: truth + noise, stamped at the scan time and delivered ``slam_latency`` later.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from quadscout.common.geometry import GRAVITY, rpy_to_matrix, wrap_angle
from quadscout.services.sensors.params import ImuParams

ANCHORS = np.array([
    [0.0, 0.0, 0.3], [12.0, 0.0, 2.5], [12.0, 8.0, 0.4],
    [0.0, 8.0, 2.2], [6.0, -0.5, 1.5], [6.0, 8.5, 0.9],
])
ANCHOR_IDS = [10, 11, 12, 13, 14, 15]
BOX = (6.8, 7.6, 4.8, 5.9, 0.2)  # x0, x1, y0, y1, height (m): an obstacle on the floor
TAG_OFFSET = np.array([0.0, 0.0, 0.1])  # body frame, m: the estimator's defaults (and the sensors')
SONAR_OFFSET = np.array([0.0, 0.0, -0.05])


@dataclass
class ScenarioConfig:
    duration: float = 60.0
    seed: int = 0
    imu_rate: float = 200.0
    uwb_rate: float = 10.0
    sonar_rate: float = 20.0
    slam_rate: float = 40.0
    accel_density: float = 0.004  # m/s^2/sqrt(Hz) (services/sensors/params.py ImuParams)
    gyro_density: float = 3.4e-4  # rad/s/sqrt(Hz) (ImuParams: 3.394e-4)
    accel_bias: tuple = (0.06, -0.08, 0.10)  # m/s^2, body
    gyro_bias_z: float = 0.004  # rad/s
    ahrs_tilt_sigma: float = math.radians(0.3)
    ahrs_tilt_tau: float = 10.0  # s
    ahrs_yaw_offset: float = 0.02  # rad: one estimator init_yaw_sigma, so the NEES sees yaw as uncertain as claimed
    ahrs_yaw_drift: float = math.radians(1.0) / 60.0  # rad/s (sensors' yaw_drift_rate_sigma)
    uwb_sigma: float = 0.1
    nlos: bool = False
    nlos_outlier_prob: float = 0.03
    sonar_sigma: float = 0.02
    box: bool = True
    slam: bool = True
    slam_sigma_xy: float = 0.03
    slam_sigma_yaw: float = math.radians(0.5)
    slam_latency: float = 0.03
    uwb_dropout: tuple | None = None  # (t0, t1) s without any UWB
    altitude: float = 0.5
    extra: dict = field(default_factory=dict)


def _phase(t):
    tau = 3.0  # starts from rest: theta' = 1 - exp(-t / tau)
    return t - tau + tau * np.exp(-t / tau)


def true_position(t):
    t = np.asarray(t, dtype=float)
    w = 2.0 * math.pi / 30.0
    s = _phase(t)
    x, y = 6.0 + 4.0 * np.sin(w * s), 4.0 + 2.5 * np.sin(2.0 * w * s)
    return np.stack([x, y, np.full_like(t, 0.5)], axis=-1)


def true_yaw(t):
    t = np.asarray(t, dtype=float)
    return 1.0 * np.sin(0.12 * t) + 0.3 * np.sin(0.31 * t + 1.0) - 0.3 * math.sin(1.0)


def _derivs(t, h=1e-3):
    p0, pp, pm = true_position(t), true_position(t + h), true_position(t - h)
    return p0, (pp - pm) / (2 * h), (pp - 2 * p0 + pm) / (h * h)


def _attitude(t, altitude_offset=0.0):
    """Roll, pitch, yaw and |f| of the thrust-only quadrotor at times t."""
    _, _, acc = _derivs(t)
    fw = acc + np.array([0.0, 0.0, GRAVITY])
    fn = np.linalg.norm(fw, axis=-1)
    zb = fw / fn[..., None]
    yaw = true_yaw(t)
    c, s = np.cos(yaw), np.sin(yaw)
    zx = c * zb[..., 0] + s * zb[..., 1]  # Rz(-yaw) zb
    zy = -s * zb[..., 0] + c * zb[..., 1]
    roll = np.arcsin(np.clip(-zy, -1, 1))
    pitch = np.arctan2(zx, zb[..., 2])
    return roll, pitch, yaw, fn


def _body_rates(t, h=1e-4):
    r0, p0, y0, _ = _attitude(t)
    r1, p1, y1, _ = _attitude(t + h)
    rm, pm, ym, _ = _attitude(t - h)
    out = np.zeros((len(t), 3))
    for k in range(len(t)):
        R = rpy_to_matrix(r0[k], p0[k], y0[k])
        Rd = (rpy_to_matrix(r1[k], p1[k], y1[k]) - rpy_to_matrix(rm[k], pm[k], ym[k])) / (2 * h)
        W = R.T @ Rd
        out[k] = [W[2, 1], W[0, 2], W[1, 0]]
    return out


def ground_height(x, y, box=True):
    if not box:
        return 0.0
    x0, x1, y0, y1, hgt = BOX
    return hgt if (x0 <= x <= x1 and y0 <= y <= y1) else 0.0


@dataclass
class Scenario:
    config: ScenarioConfig
    events: list  # (delivery_time, kind, payload), sorted
    t: np.ndarray  # IMU stamps
    pos: np.ndarray
    vel: np.ndarray
    yaw: np.ndarray
    nlos_ranges: int = 0
    total_ranges: int = 0


def make_scenario(cfg: ScenarioConfig | None = None) -> Scenario:
    cfg = cfg or ScenarioConfig()
    rng = np.random.default_rng(cfg.seed)
    dt = 1.0 / cfg.imu_rate
    n = int(round(cfg.duration * cfg.imu_rate))
    t = np.arange(1, n + 1) * dt
    pos, vel, _ = _derivs(t)
    roll, pitch, yaw, fn = _attitude(t)
    rates = _body_rates(t)
    # AHRS tilt error: first-order Gauss-Markov
    a = math.exp(-dt / cfg.ahrs_tilt_tau)
    q = cfg.ahrs_tilt_sigma * math.sqrt(1 - a * a)
    tilt = np.zeros((n, 2))
    tilt[0] = rng.normal(0, cfg.ahrs_tilt_sigma, 2)
    for k in range(1, n):
        tilt[k] = a * tilt[k - 1] + rng.normal(0, q, 2)
    sa = cfg.accel_density * math.sqrt(cfg.imu_rate)
    sg = cfg.gyro_density * math.sqrt(cfg.imu_rate)
    f_meas = np.zeros((n, 3))
    f_meas[:, 2] = fn
    # the accelerometer bias wanders as the sensors' does (the estimator models that walk; a constant bias made
    # its vertical channel look conservative); a generator of its own keeps every other draw as it was
    imu = ImuParams()
    phi = math.exp(-dt / imu.accel_bias_tau)
    steps = np.random.default_rng(cfg.seed + 1000).normal(0, imu.accel_bias_random_walk * math.sqrt(dt), (n, 3))
    steps[0] = 0.0
    walk = lfilter([1.0], [1.0, -phi], steps, axis=0)  # walk[k] = phi walk[k-1] + steps[k]
    f_meas += np.asarray(cfg.accel_bias) + walk + rng.normal(0, sa, (n, 3))
    w_meas = rates + np.array([0.0, 0.0, cfg.gyro_bias_z]) + rng.normal(0, sg, (n, 3))
    events = []
    for k in range(n):
        ahrs = (roll[k] + tilt[k, 0], pitch[k] + tilt[k, 1], float(wrap_angle(yaw[k] + cfg.ahrs_yaw_offset + cfg.ahrs_yaw_drift * t[k])))
        events.append((t[k], 0, "imu", (t[k], f_meas[k], w_meas[k], *ahrs)))
    Rk = [rpy_to_matrix(roll[k], pitch[k], yaw[k]) for k in range(n)]
    tag = pos + np.array([R @ TAG_OFFSET for R in Rk])
    sonar_pt = pos + np.array([R @ SONAR_OFFSET for R in Rk])
    every = lambda rate: max(1, int(round(cfg.imu_rate / rate)))  # noqa: E731
    nlos_count = total = 0
    for k in range(0, n, every(cfg.uwb_rate)):
        if cfg.uwb_dropout and cfg.uwb_dropout[0] <= t[k] < cfg.uwb_dropout[1]:
            continue
        d = np.linalg.norm(ANCHORS - tag[k], axis=1)
        r = d + rng.normal(0, cfg.uwb_sigma, len(d))
        if cfg.nlos:
            # two anchors are blocked from part of the path: positive bias 0.3-1.2 m
            if pos[k, 0] > 8.0:
                r[0] += rng.uniform(0.3, 1.2)
                nlos_count += 1
            if pos[k, 1] > 5.0:
                r[1] += rng.uniform(0.3, 1.2)
                nlos_count += 1
            out = rng.random(len(d)) < cfg.nlos_outlier_prob
            r[out] += rng.uniform(0.5, 3.0, int(out.sum()))
            nlos_count += int(out.sum())
        total += len(d)
        events.append((t[k], 1, "uwb", (t[k], list(ANCHOR_IDS), r)))
    for k in range(0, n, every(cfg.sonar_rate)):
        hgt = sonar_pt[k, 2] - ground_height(sonar_pt[k, 0], sonar_pt[k, 1], cfg.box)
        ct = math.cos(roll[k]) * math.cos(pitch[k])
        events.append((t[k], 1, "sonar", (t[k], hgt / ct + rng.normal(0, cfg.sonar_sigma))))
    if cfg.slam:
        cov = np.diag([cfg.slam_sigma_xy**2, cfg.slam_sigma_xy**2, cfg.slam_sigma_yaw**2])
        for k in range(0, n, every(cfg.slam_rate)):
            zx = pos[k, 0] + rng.normal(0, cfg.slam_sigma_xy)
            zy = pos[k, 1] + rng.normal(0, cfg.slam_sigma_xy)
            zyaw = float(wrap_angle(yaw[k] + rng.normal(0, cfg.slam_sigma_yaw)))
            events.append((t[k] + cfg.slam_latency, 2, "slam", (t[k], zx, zy, zyaw, cov)))
    events.sort(key=lambda e: (e[0], e[1]))
    return Scenario(cfg, events, t, pos, vel, yaw, nlos_count, total)


@dataclass
class RunResult:
    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    yaw: np.ndarray
    P: np.ndarray
    true_pos: np.ndarray
    true_vel: np.ndarray
    true_yaw: np.ndarray

    def horizontal_rmse(self, t0: float = 0.0) -> float:
        m = self.t >= t0
        e = self.pos[m, :2] - self.true_pos[m, :2]
        return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))

    def yaw_rmse(self, t0: float = 0.0) -> float:
        m = self.t >= t0
        e = wrap_angle(self.yaw[m] - self.true_yaw[m])
        return float(np.sqrt(np.mean(e * e)))

    def horizontal_error(self) -> np.ndarray:
        return np.linalg.norm(self.pos[:, :2] - self.true_pos[:, :2], axis=1)

    def nees(self, idx=(0, 1, 2, 3, 4, 5, 6)) -> np.ndarray:
        idx = list(idx)
        out = np.zeros(len(self.t))
        for k in range(len(self.t)):
            e = np.concatenate([self.pos[k] - self.true_pos[k], self.vel[k] - self.true_vel[k],
                                [wrap_angle(self.yaw[k] - self.true_yaw[k])]])[idx]
            P = self.P[k][np.ix_(idx, idx)]
            out[k] = e @ np.linalg.solve(P, e)
        return out


class StateTrace:
    """The estimator's state after each recorded step: stamp (s), position (m) and velocity (m/s) in the world
    frame, yaw (rad), covariance."""

    def __init__(self) -> None:
        self.t: list = []
        self.pos: list = []
        self.vel: list = []
        self.yaw: list = []
        self.P: list = []

    def record(self, s) -> None:
        """Append the state s (the estimator's state())."""
        self.t.append(s.stamp)
        self.pos.append(s.position)
        self.vel.append(s.velocity)
        self.yaw.append(s.yaw)
        self.P.append(s.covariance)


def run(estimator, scenario: Scenario, record_every: int = 1) -> RunResult:
    """Feed the scenario's events to the estimator; record the estimate after every IMU sample."""
    est = estimator
    est.set_anchors(ANCHOR_IDS, ANCHORS)
    trace, idx = StateTrace(), []
    imu_k = -1
    for _, _, kind, payload in scenario.events:
        if kind == "imu":
            imu_k += 1
            est.on_imu(*payload)
            if est.initialized and imu_k % record_every == 0:
                trace.record(est.state())
                idx.append(imu_k)
        elif kind == "uwb":
            est.on_uwb(*payload)
        elif kind == "sonar":
            est.on_sonar(*payload)
        elif kind == "slam":
            est.on_slam_pose(*payload)
    idx = np.array(idx, dtype=int)
    return RunResult(np.array(trace.t), np.array(trace.pos), np.array(trace.vel), np.array(trace.yaw),
                     np.array(trace.P), scenario.pos[idx], scenario.vel[idx], scenario.yaw[idx])
