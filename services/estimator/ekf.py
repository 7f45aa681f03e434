"""The estimator's EKF: IMU prediction, UWB / sonar / scan-matched-pose corrections (docs/estimator.md).

State (world ENU, 12):
    x = [px, py, pz, vx, vy, vz, yaw, bax, bay, baz, bgz, bahrs]
position (m), velocity (m/s), yaw (rad), accelerometer bias (body FLU, m/s^2), gyro-z bias (rad/s), and
the offset of the AHRS's yaw from the world yaw (rad). Roll and pitch are not estimated: they come from the
vehicle's AHRS with every IMU sample and are passed through. The AHRS yaw is referenced to where the
vehicle was switched on and drifts slowly (indoors, without a magnetometer), so it is a measurement of
yaw + bahrs, with bahrs a random walk. It holds yaw until the map exists (without it the gyro bias turns
yaw by ~0.5 deg/s, and the first accelerations let UWB pull a yaw of 11 deg sigma several degrees off,
which the map then kept: its frame is the estimate at its first scan); then the scan-matched pose holds
yaw and bahrs follows the AHRS's drift. With motion, UWB makes yaw observable through the accelerations.

Prediction, at every IMU sample (dt to the previous one), with f the specific force (body FLU, m/s^2) and
omega the angular rate (body, rad/s):
    a   = R(roll, pitch, yaw) (f - b_a) - [0, 0, g]
    p  += v dt + a dt^2 / 2
    v  += a dt
    yaw += dt (q sin(roll) + (r - b_g) cos(roll)) / cos(pitch)     (thesis eq. 3.42, psi-dot)
Process noise from the noise densities (white acceleration noise of density s integrated twice):
    Q_pp = s^2 dt^3/3,  Q_pv = s^2 dt^2/2,  Q_vv = s^2 dt,  Q_yaw = s_g^2 dt,  Q_b = rw^2 dt

Measurements, each gated by its Mahalanobis distance d^2 = y^T S^-1 y <= chi2.ppf(gate_prob, dof):
    UWB range  r_i = |p - a_i|                          ('ranges' mode, one scalar update per range)
    UWB fix    (x, y) from trilateration.trilaterate      ('trilateration' mode, the fix's covariance as R)
    sonar      range cos(roll) cos(pitch) + ground_offset = pz
    slam/pose  (x, y, yaw) with the mapper's 3x3 covariance
    AHRS yaw   yaw + bahrs, every ahrs_yaw_every-th IMU sample
A measurement stamped dt_m before the last IMU sample is compared with the state carried back to its stamp.
UWB and sonar (dt_m a few ms) are carried back by the estimated velocity and yaw rate: h(x) uses p - v dt_m
and yaw - yaw_rate dt_m, good to a dt_m^2/2. slam/pose comes a lockstep_delay late (150 ms), when the vehicle
may be starting or ending a turn at 65 deg/s: a constant rate there is wrong by 0.61 deg RMS, 4.9 deg at worst
(measured on map1's flight; 0.27 and 2.3 deg at 100 ms), ten times what the scan match is good to. So it is
carried back by the motion the filter itself integrated since its stamp:
    h(x) = [p_xy - (D_xy(now) - D_xy(t_m)), yaw - (D_yaw(now) - D_yaw(t_m))]
with D the running sum of the predicted increments (v dt + a dt^2/2, yaw_rate dt), kept per IMU sample for
slam_max_latency. An error in v or b_g now was (to first order) the same over those dt_m, so the Jacobian's
velocity and gyro bias terms stay -dt_m and -dt_m d(yaw rate)/d(b_g).

Before the first measured sonar range the vehicle stands where it was switched on, and the sonar reads closer
than its minimum: then every IMU sample also fuses 'yaw rate = 0' (a zero angular rate update), which gives the
gyro bias before take-off and so the yaw the map's frame starts from (on_ground).

No method raises on bad input: each on_* returns True when the measurement was used and counts the reason
in ``counters`` when it was not.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from quadscout.common.config import VehicleParams
from quadscout.common.geometry import GRAVITY, rpy_to_matrix, wrap_angle
from quadscout.services.estimator.nlos import InnovationRings, nlos_screen
from quadscout.services.estimator.params import EstimatorParams
from quadscout.services.estimator.trilateration import UwbFix, chi2_threshold, range_sigma, trilaterate

STATE_NAMES = ("px", "py", "pz", "vx", "vy", "vz", "yaw", "bax", "bay", "baz", "bgz", "bahrs")
NX = len(STATE_NAMES)
IP, IV, IYAW, IBA, IBG, IAHRS = 0, 3, 6, 7, 10, 11
assert IV == IP + 3  # position and velocity are one contiguous 6-block (the NLOS screen's P6)

COUNTER_NAMES = (
    "imu", "imu_out_of_order", "imu_jump", "imu_resync", "imu_bad", "imu_gap", "imu_before_init",
    "uwb_epochs", "uwb_bad", "uwb_unknown_anchor", "uwb_bad_range", "uwb_before_init",
    "uwb_range_used", "uwb_range_gated", "uwb_range_nlos", "uwb_fix_used", "uwb_fix_gated", "uwb_fix_failed", "uwb_resets",
    "uwb_reacquired",
    "sonar_used", "sonar_gated", "sonar_bad", "sonar_steps", "sonar_step_pending", "sonar_tilted",
    "sonar_before_init", "sonar_out_of_span",
    "slam_used", "slam_gated", "slam_bad", "slam_too_old", "slam_before_init", "slam_corrections",
    "ahrs_used", "ahrs_gated", "ahrs_rereferenced",
    "ground_readings", "zaru_used", "zaru_gated",
    "numerical",
)


@dataclass
class EstimatorState:
    """The estimate at ``stamp`` (s, sim time): world ENU, SI units.

    covariance is the full NX x NX (12 x 12) covariance in STATE_NAMES order; roll and pitch are the AHRS's, passed
    through (not in the covariance).
    """

    stamp: float
    position: np.ndarray
    velocity: np.ndarray
    roll: float
    pitch: float
    yaw: float
    covariance: np.ndarray
    accel_bias: np.ndarray
    gyro_bias: float


def mahalanobis2(y: np.ndarray, S: np.ndarray) -> float:
    """y^T S^-1 y. Closed form for 1 and 2 dimensions: numpy's solve costs ~15 us of overhead on them."""
    if len(y) == 1:
        return float(y[0] * y[0] / S[0, 0])
    if len(y) == 2:
        a, b, c = float(S[0, 0]), 0.5 * float(S[0, 1] + S[1, 0]), float(S[1, 1])
        det = a * c - b * b
        if not det > 0.0:
            raise np.linalg.LinAlgError("innovation covariance not positive definite")
        y0, y1 = float(y[0]), float(y[1])
        return (c * y0 * y0 - 2.0 * b * y0 * y1 + a * y1 * y1) / det
    return float(y @ np.linalg.solve(S, y))


class _InsEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear mean propagation done by the caller (passed as ``u``)."""

    def predict_x(self, u=0):
        self.x = u


_EYE = np.eye(NX)  # the prediction's Jacobian starts from it at every IMU sample


def _finite(*values) -> bool:
    return all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values)


class Estimator:
    """Drive it with on_imu / on_uwb / on_sonar / on_slam_pose in stamp order (slam/pose may lag)."""

    def __init__(self, params: EstimatorParams | None = None, sonar_mount: Sequence[float] | None = None,
                 uwb_mount: Sequence[float] | None = None) -> None:
        """`sonar_mount`, `uwb_mount`: the sonar and the UWB tag in the body frame (m); default the vehicle's
        ([vehicle] in the config)."""
        self.params = params or EstimatorParams()
        if self.params.uwb_mode not in ("ranges", "trilateration"):
            raise ValueError(f"uwb_mode must be 'ranges' or 'trilateration', not {self.params.uwb_mode!r}")
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self.initialized = False
        self._ekf = _InsEKF(NX, 1)
        self._ekf.x = np.zeros(NX)
        self._slam_correction: int | None = None  # SlamPose.correction of the last slam/pose (None: none yet)
        self._anchors: dict[int, np.ndarray] = {}
        self._stamp: float | None = None  # last IMU stamp
        self._imu_stamp_rejects = 0
        self._roll = 0.0
        self._pitch = 0.0
        self._ahrs_yaw: float | None = None
        self._yaw_rate = 0.0  # world yaw rate of the last prediction (bias removed)
        self._dyaw_dbg = -1.0  # d(yaw rate)/d(b_g) = -cos(roll)/cos(pitch)
        self._ground_until = -math.inf  # on the ground until this stamp (the sonar read too close)
        self._left_ground = False  # the sonar has measured a range: the vehicle has taken off once
        # (stamp, D_x, D_y, D_yaw) after each prediction: the motion integrated so far (m, m, rad unwrapped)
        self._motion: deque[tuple[float, float, float, float]] = deque()
        self._sonar_alt: float | None = None  # last tilt-compensated sonar altitude (before init)
        self._ground_offset = 0.0
        self._ground_offset_var = 0.0
        self._step_candidates: list[float] = []
        self._uwb_bad_epochs = 0
        self._ahrs_count = 0  # IMU samples since the last AHRS yaw update
        self._ahrs_gated_run = 0  # AHRS yaw samples gated in a row
        self._epoch_nlos = 0  # ranges of the current epoch set aside as NLOS
        self._epoch_short = 0  # ranges of the current epoch far shorter than predicted
        self._epoch_ids: list[int] = []  # anchor ids of the current epoch's ranges (after validation)
        self._innov = InnovationRings(self.params.uwb_nlos_window)  # per anchor: normalised innovations (NLOS)
        self._last_fix: UwbFix | None = None
        self._last_fix_stamp: float | None = None
        self._pending_fix: tuple | None = None
        self._q_dt = -1.0
        self._Q = np.zeros((NX, NX))
        self._gate = {k: chi2_threshold(self.params.gate_prob, k) for k in (1, 2, 3)}
        self._R = np.eye(3)  # body -> world rotation of the last IMU sample (AHRS roll, pitch; yaw)
        self._m_tag = np.asarray(VehicleParams().uwb_mount if uwb_mount is None else uwb_mount,
                                 dtype=float).reshape(3)
        self._m_sonar = np.asarray(VehicleParams().sonar_mount if sonar_mount is None else sonar_mount,
                                   dtype=float).reshape(3)

    # ------------------------------------------------------------------------------------------ inputs
    def set_anchors(self, ids, positions) -> None:
        """Anchor ids (ints) and their world positions (N x 3, m). Replaces the previous set."""
        try:
            positions = np.asarray(positions, dtype=float).reshape(-1, 3)
            ids = [int(i) for i in ids]
        except (TypeError, ValueError, OverflowError) as e:
            raise ValueError(f"set_anchors: integer ids and N x 3 positions expected ({e})") from e
        if len(ids) != len(positions) or len(set(ids)) != len(ids) or not _finite(positions):
            raise ValueError("set_anchors: ids and N x 3 finite positions expected")
        self._anchors = {i: positions[k].copy() for k, i in enumerate(ids)}

    def on_imu(self, stamp: float, specific_force, angular_rate, roll: float, pitch: float,
               ahrs_yaw: float) -> bool:
        """One IMU sample: specific force (body FLU, m/s^2), angular rate (body, rad/s), AHRS attitude (rad).

        Predicts the state to ``stamp``; the first sample after start (or before initialisation) only
        records the stamp and the attitude."""
        try:
            f = np.asarray(specific_force, dtype=float).reshape(3)
            w = np.asarray(angular_rate, dtype=float).reshape(3)
            stamp = float(stamp)
            roll, pitch, ahrs_yaw = float(roll), float(pitch), float(ahrs_yaw)
        except (TypeError, ValueError):
            self.counters["imu_bad"] += 1
            return False
        p = self.params
        # 200 times a second: on six numbers plain Python is several µs cheaper than numpy's reductions
        fl, wl = f.tolist(), w.tolist()
        if not all(map(math.isfinite, (*fl, *wl, stamp, roll, pitch, ahrs_yaw))):
            self.counters["imu_bad"] += 1
            return False
        if (max(map(abs, fl)) > p.imu_max_accel or max(map(abs, wl)) > p.imu_max_rate
                or abs(roll) > math.pi or abs(pitch) > 0.5 * math.pi - 1e-3 or abs(ahrs_yaw) > 100.0):
            self.counters["imu_bad"] += 1
            return False
        if self._stamp is not None and not (0.0 < stamp - self._stamp <= p.imu_max_jump):
            self.counters["imu_out_of_order" if stamp <= self._stamp else "imu_jump"] += 1
            self._imu_stamp_rejects += 1
            if self._imu_stamp_rejects < p.imu_resync_after:
                return False
            # the time base itself was wrong (or time really jumped): start again from this sample
            self.counters["imu_resync"] += 1
            self._stamp = None
        self._imu_stamp_rejects = 0
        prev = self._stamp
        self._stamp, self._roll, self._pitch, self._ahrs_yaw = stamp, roll, pitch, ahrs_yaw
        self.counters["imu"] += 1
        if not self.initialized or prev is None:
            self._motion.clear()  # no prediction bridges this sample to the one before
            yaw = float(self._ekf.x[IYAW]) if self.initialized else ahrs_yaw
            self._R = rpy_to_matrix(roll, pitch, yaw)
            if not self.initialized:
                self.counters["imu_before_init"] += 1
            return self.initialized
        dt = stamp - prev
        if dt > p.imu_max_dt:
            self.counters["imu_gap"] += 1
            dt = p.imu_max_dt
        if not self._predict(dt, f, w):
            self._motion.clear()
            return False
        if p.ground_zaru and stamp <= self._ground_until:
            self._zaru_update(dt)
        self._ahrs_count += 1
        if 0 < p.ahrs_yaw_every <= self._ahrs_count:
            self._ahrs_count = 0
            self._ahrs_update(ahrs_yaw)
        return True

    def on_uwb(self, stamp: float, anchor_ids, ranges) -> bool:
        """One UWB epoch: ranges (m) to the anchors named by anchor_ids, measured at stamp (s)."""
        try:
            stamp = float(stamp)
            ids = list(anchor_ids)
            r = np.asarray(ranges, dtype=float).ravel()
        except (TypeError, ValueError):
            self.counters["uwb_bad"] += 1
            return False
        if len(ids) != len(r) or not math.isfinite(stamp):
            self.counters["uwb_bad"] += 1
            return False
        self.counters["uwb_epochs"] += 1
        apos, rr, seen = [], [], set()
        self._epoch_ids: list[int] = []
        for i, ri in zip(ids, r, strict=True):
            try:
                key = int(i)
                if key != i:  # 10.5 is not anchor 10
                    key = None
            except (TypeError, ValueError, OverflowError):
                key = None
            if key is None or key not in self._anchors or key in seen:
                self.counters["uwb_unknown_anchor"] += 1
                continue
            if not (math.isfinite(ri) and 0.0 < ri <= self.params.uwb_max_range):
                self.counters["uwb_bad_range"] += 1
                continue
            seen.add(key)
            apos.append(self._anchors[key])
            self._epoch_ids.append(key)
            rr.append(ri)
        if not rr:
            return False
        A = np.array(apos)
        rr = np.array(rr)
        if not self.initialized:
            self.counters["uwb_before_init"] += 1
            return self._try_init(stamp, A, rr)
        self._epoch_nlos = self._epoch_short = 0
        P = self._ekf.P
        # re-acquisition after a long outage: from metres off, a linearised range update can settle in a wrong
        # place; a fresh fix (linear start + Gauss-Newton) cannot. The velocity keeps its estimate and its
        # covariance: after an outage both are still honest.
        lost = max(P[IP, IP], P[IP + 1, IP + 1]) > self.params.init_max_pos_sigma ** 2
        if lost and len(rr) >= 3 and self._reset_from_fix(stamp, A, rr, velocity=False):
            self.counters["uwb_reacquired"] += 1
            return True
        try:
            if self.params.uwb_mode == "ranges":
                used = self._uwb_ranges(stamp, A, rr)
            else:
                used = self._uwb_fix(stamp, A, rr)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            self.counters["numerical"] += 1
            return False
        # an epoch in which most of what UWB said was gated is a sign that the estimate walked off (a few
        # ranges can still pass the gate then, along directions where the error happens to be small)
        # (ranges set aside as NLOS count neither way: long ranges are normal in a building. But an epoch of
        # >= 3 ranges of which nothing could be used is bad: never lock UWB out; and so is one with as many
        # ranges far too short as used ones: NLOS only lengthens ranges, a state that walked off does not)
        if (used >= 0.5 * (len(rr) - self._epoch_nlos) and (used > 0 or len(rr) < 3)
                and self._epoch_short < max(1, used)):
            self._uwb_bad_epochs = 0
        else:
            self._uwb_bad_epochs += 1
            if self._uwb_bad_epochs >= self.params.uwb_reset_after:
                self._reset_from_fix(stamp, A, rr)
        return used > 0

    def on_sonar(self, stamp: float, range_m: float) -> bool:
        """One down-looking sonar range (m, along body -z) at stamp (s)."""
        p = self.params
        try:
            stamp, rng = float(stamp), float(range_m)
        except (TypeError, ValueError):
            self.counters["sonar_bad"] += 1
            return False
        in_span = p.sonar_min_range <= rng <= p.sonar_max_range
        if not (math.isfinite(stamp) and math.isfinite(rng)) or not in_span:
            self.counters["sonar_bad"] += 1
            return False
        self._left_ground = True
        self._ground_until = -math.inf
        c = math.cos(self._roll) * math.cos(self._pitch)
        if math.acos(max(-1.0, min(1.0, c))) > p.sonar_max_tilt:
            self.counters["sonar_tilted"] += 1
            return False
        # tilt-compensated height of the body origin above the surface under the vehicle (lever arm too)
        h = rng * c - float(self._R[2] @ self._m_sonar)
        if not self.initialized:
            self._sonar_alt = h
            self.counters["sonar_before_init"] += 1
            return False
        return self._sonar_update(stamp, h)

    def on_sonar_reading(self, stamp: float, range_m: float, min_range: float, max_range: float) -> bool:
        """A sensor/sonar message, with the sensor's own limits (m), which it reads when it has no echo: a
        range strictly between them is measured (on_sonar); at or below min_range something is too close to
        measure (on_ground); at max_range nothing is in range. True if the range was used."""
        try:
            range_m, min_range, max_range = float(range_m), float(min_range), float(max_range)
        except (TypeError, ValueError):
            self.counters["sonar_bad"] += 1
            return False
        if min_range < range_m < max_range:
            return self.on_sonar(stamp, range_m)
        self.counters["sonar_out_of_span"] += 1
        if range_m <= min_range:
            self.on_ground(stamp)
        return False

    def on_ground(self, stamp: float) -> None:
        """The down-looking sonar read closer than its minimum range at stamp (s). Before the first range it
        measures, that is the vehicle standing where it was switched on (its legs put the sonar ~5 cm over the
        floor), so it does not turn: until stamp + ground_hold every IMU sample also fuses 'yaw rate = 0',
        which measures the gyro bias (zero angular rate update). Once it has measured a range, too close can
        also be a table top passing under it in flight (map2_obstacles), so it is only counted."""
        try:
            stamp = float(stamp)
        except (TypeError, ValueError):
            self.counters["sonar_bad"] += 1
            return
        if not math.isfinite(stamp):
            self.counters["sonar_bad"] += 1
            return
        self.counters["ground_readings"] += 1
        if not self._left_ground:
            self._ground_until = max(self._ground_until, stamp + self.params.ground_hold)

    def on_slam_pose(self, stamp: float, x: float, y: float, yaw: float, cov, correction: int = 0) -> bool:
        """Scan-matched pose (world = map frame, m, rad) with its 3x3 covariance, measured at stamp (s).

        correction: the mapper's map-correction count (SlamPose.correction). When it changes, the map frame
        jumped (a loop closed or the UWB priors moved the map): the jump is not motion, so it is not filtered
        (the gate would refuse it, or the velocity absorb it): position and yaw are shifted onto the new frame
        (velocity, biases and covariance untouched; counted in slam_corrections) and filtering goes on."""
        try:
            stamp = float(stamp)
            z = np.array([float(x), float(y), float(yaw)])
            R = np.asarray(cov, dtype=float).reshape(3, 3)
        except (TypeError, ValueError):
            self.counters["slam_bad"] += 1
            return False
        if not (math.isfinite(stamp) and _finite(z, R)):
            self.counters["slam_bad"] += 1
            return False
        R = 0.5 * (R + R.T)
        try:
            np.linalg.cholesky(R)
        except np.linalg.LinAlgError:
            self.counters["slam_bad"] += 1
            return False
        if not self.initialized:
            self.counters["slam_before_init"] += 1
            return False
        lag = self._lag(stamp)
        if lag > self.params.slam_max_latency:
            self.counters["slam_too_old"] += 1
            return False
        x_ = self._ekf.x
        H = np.zeros((3, NX))
        H[0, IP], H[1, IP + 1] = 1.0, 1.0
        H[0, IV], H[1, IV + 1] = -lag, -lag
        H[2, IYAW] = 1.0
        H[2, IBG] = -lag * self._dyaw_dbg
        dx, dy, dyaw = self._motion_since(stamp, lag)
        hx = np.array([x_[IP] - dx, x_[IP + 1] - dy, x_[IYAW] - dyaw])
        if correction != self._slam_correction:
            first = self._slam_correction is None
            self._slam_correction = correction
            if not first:
                jump = z - hx
                x_[IP] += jump[0]
                x_[IP + 1] += jump[1]
                x_[IYAW] = wrap_angle(float(x_[IYAW] + wrap_angle(float(jump[2]))))
                self.counters["slam_corrections"] += 1
                return True
        ok = self._gated_update(z, hx, H, R, angle_row=2)
        if ok:
            self.counters["slam_used"] += 1
        elif ok is False:
            self.counters["slam_gated"] += 1
        return bool(ok)

    # ------------------------------------------------------------------------------------------ outputs
    def state(self) -> EstimatorState | None:
        """The current estimate, or None before initialisation."""
        if not self.initialized:
            return None
        x = self._ekf.x
        return EstimatorState(
            stamp=float(self._stamp), position=x[IP:IP + 3].copy(), velocity=x[IV:IV + 3].copy(),
            roll=self._roll, pitch=self._pitch, yaw=float(x[IYAW]), covariance=self._ekf.P.copy(),
            accel_bias=x[IBA:IBA + 3].copy(), gyro_bias=float(x[IBG]),
        )

    def last_fix(self) -> tuple[float, UwbFix] | None:
        """(stamp, fix) of the latest trilateration, for state/uwb_fix (debugging).

        In 'ranges' mode the fix is solved here, on demand, from the latest epoch with >= 3 ranges."""
        if self._pending_fix is not None:
            pending, self._pending_fix = self._pending_fix, None
            self._fix(*pending)
        if self._last_fix is None:
            return None
        return self._last_fix_stamp, self._last_fix

    @property
    def n_anchors(self) -> int:
        """How many anchors set_anchors gave (0: UWB cannot be used yet)."""
        return len(self._anchors)

    @property
    def ground_offset(self) -> float:
        """Height (m) of the surface under the vehicle that the sonar is referenced to (0 = the floor)."""
        return self._ground_offset

    # ------------------------------------------------------------------------------------------ internals
    def _lag(self, stamp: float) -> float:
        """How long before the last IMU sample the measurement was taken (s); negative if after."""
        return max(-self.params.imu_max_dt, self._stamp - stamp) if self._stamp is not None else 0.0

    def _motion_since(self, stamp: float, lag: float) -> tuple[float, float, float]:
        """(dx, dy, dyaw) the filter predicted between `stamp` and the last IMU sample (m, m, rad), linear
        between the samples around `stamp`; v lag and yaw_rate lag where the history does not reach it."""
        hist = self._motion
        if not hist or not hist[0][0] <= stamp <= hist[-1][0]:
            x = self._ekf.x
            return lag * x[IV], lag * x[IV + 1], lag * self._yaw_rate
        now = hist[-1]
        k = bisect.bisect_left(hist, stamp, key=lambda e: e[0])
        b = hist[k]
        if b[0] > stamp:  # between samples k - 1 and k (k >= 1 as hist[0] <= stamp)
            a = hist[k - 1]
            u = (stamp - a[0]) / (b[0] - a[0])
            b = (stamp, *(a[i] + u * (b[i] - a[i]) for i in (1, 2, 3)))
        return now[1] - b[1], now[2] - b[2], now[3] - b[3]

    def _process_noise(self, dt: float) -> np.ndarray:
        if abs(dt - self._q_dt) > 1e-9:
            p = self.params
            Q = np.zeros((NX, NX))
            for k in range(3):
                # the AHRS tilt error (g * d_tilt) is horizontal; vertically only the sensor noise counts
                s2 = p.accel_noise_density**2 + (p.accel_unmodelled_density**2 if k < 2 else 0.0)
                Q[IP + k, IP + k] = s2 * dt**3 / 3.0
                Q[IP + k, IV + k] = Q[IV + k, IP + k] = s2 * dt**2 / 2.0
                Q[IV + k, IV + k] = s2 * dt
                Q[IBA + k, IBA + k] = p.accel_bias_rw**2 * dt
            Q[IYAW, IYAW] = p.gyro_noise_density**2 * dt
            Q[IBG, IBG] = p.gyro_bias_rw**2 * dt
            Q[IAHRS, IAHRS] = p.ahrs_offset_rw**2 * dt
            self._Q, self._q_dt = Q, dt
        return self._Q

    def _predict(self, dt: float, f: np.ndarray, w: np.ndarray) -> bool:
        ekf = self._ekf
        x = ekf.x
        yaw = x[IYAW]
        cr, sr = math.cos(self._roll), math.sin(self._roll)
        cp, sp = math.cos(self._pitch), math.sin(self._pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        # R = Rz(yaw) Ry(pitch) Rx(roll), written out (common.geometry.rpy_to_matrix) to save the call
        R = np.array([
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ])
        self._R = R
        fb = f - x[IBA:IBA + 3]
        aw = R @ fb
        acc = aw.copy()
        acc[2] -= GRAVITY
        if abs(cp) < 1e-3:
            self.counters["imu_bad"] += 1
            return False
        yaw_rate = (w[1] * sr + (w[2] - x[IBG]) * cr) / cp
        self._yaw_rate = yaw_rate
        self._dyaw_dbg = -cr / cp
        xn = x.copy()
        step = x[IV:IV + 3] * dt + 0.5 * dt * dt * acc
        xn[IP:IP + 3] += step
        xn[IV:IV + 3] += acc * dt
        xn[IYAW] = wrap_angle(yaw + yaw_rate * dt)
        # Jacobian: dR/dyaw (f - b) = [-aw_y, aw_x, 0]
        F = _EYE.copy()
        dt2 = 0.5 * dt * dt
        for k in range(3):
            F[IP + k, IV + k] = dt
        F[IP, IYAW], F[IP + 1, IYAW] = -aw[1] * dt2, aw[0] * dt2
        F[IV, IYAW], F[IV + 1, IYAW] = -aw[1] * dt, aw[0] * dt
        F[IP:IP + 3, IBA:IBA + 3] = -dt2 * R
        F[IV:IV + 3, IBA:IBA + 3] = -dt * R
        F[IYAW, IBG] = -dt * cr / cp
        ekf.F = F
        ekf.Q = self._process_noise(dt)
        P0 = ekf.P
        ekf.predict(u=xn)
        if not (np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.P))):
            # should not happen with inputs inside the plausibility limits; keep the filter alive if it does
            ekf.x, ekf.P = x, P0
            self.counters["numerical"] += 1
            return False
        hist = self._motion
        d = hist[-1] if hist else (0.0, 0.0, 0.0, 0.0)
        hist.append((self._stamp, d[1] + float(step[0]), d[2] + float(step[1]), d[3] + yaw_rate * dt))
        # keep one sample older than any slam/pose still used, so that its stamp lies inside
        while len(hist) > 2 and hist[1][0] < self._stamp - self.params.slam_max_latency:
            hist.popleft()
        return True

    def _gated_update(self, z, hx, H, R, angle_row: int | None = None) -> bool | None:
        """Mahalanobis-gated EKF update through filterpy. True used, False gated, None numerical failure."""
        ekf = self._ekf
        y = z - hx
        if angle_row is not None:
            y[angle_row] = wrap_angle(float(y[angle_row]))
        S = H @ ekf.P @ H.T + R
        try:
            d2 = mahalanobis2(y, S)
        except (np.linalg.LinAlgError, ZeroDivisionError):
            self.counters["numerical"] += 1
            return None
        if not math.isfinite(d2):
            self.counters["numerical"] += 1
            return None
        if d2 > self._gate[len(y)]:
            return False
        x0, P0 = ekf.x.copy(), ekf.P.copy()
        if angle_row is None:
            ekf.update(z, lambda _x: H, lambda _x: hx, R=R)
        else:
            # the residual is the wrapped one computed above
            ekf.update(z, lambda _x: H, lambda _x: hx, R=R, residual=lambda _a, _b: y)
            ekf.x[IYAW] = wrap_angle(float(ekf.x[IYAW]))
        ekf.P = 0.5 * (ekf.P + ekf.P.T)
        if not (np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.P))):
            ekf.x, ekf.P = x0, P0
            self.counters["numerical"] += 1
            return None
        return True

    def _range_sigma(self, r: np.ndarray) -> np.ndarray:
        return range_sigma(r, self.params.uwb_sigma, self.params.uwb_sigma_per_m)

    def _fix(self, stamp: float, A: np.ndarray, r: np.ndarray, z: float) -> UwbFix | None:
        """Trilateration of the tag, returned as the body origin's position (z: the body origin's altitude)."""
        p = self.params
        if len(r) < 3:
            return None
        lever = self._R @ self._m_tag
        fix = trilaterate(A, r, p.uwb_sigma, p.uwb_sigma_per_m, p.trilat_weight_power,
                          z + lever[2] if p.trilat_fix_z else None, p.trilat_iterations, p.trilat_residual_prob)
        if fix is not None:
            fix.position = fix.position - lever
            self._last_fix, self._last_fix_stamp, self._pending_fix = fix, stamp, None
        return fix

    def _nlos_screen(self, lag: float, A: np.ndarray, r: np.ndarray, sig: np.ndarray) -> np.ndarray:
        """The NLOS test (services/estimator/nlos.py) of every range of the epoch against the prediction at
        the epoch's start (before any of its updates); returns the mask of the ranges kept.

        Against the start, because after an outage the first updates of an epoch shrink P, and the epoch's
        other ranges, still far off, must not look NLOS."""
        p = self.params
        x, P = self._ekf.x, self._ekf.P
        tag = x[IP:IP + 3] - lag * x[IV:IV + 3] + self._R @ self._m_tag
        # the one-sided test needs a prediction better than a range
        one_sided = max(P[IP, IP], P[IP + 1, IP + 1], P[IP + 2, IP + 2]) <= float(np.min(sig)) ** 2
        rings = self._innov
        keep, self._epoch_short = nlos_screen(
            tag, A, r, sig, np.ascontiguousarray(P[IP:IP + 6, IP:IP + 6]), lag, rings.slots(self._epoch_ids),
            rings.hist, rings.count, rings.head, p.uwb_nlos_std, p.uwb_nlos_gate, one_sided,
            math.sqrt(self._gate[1]))
        n = int(len(r) - np.count_nonzero(keep))
        self._epoch_nlos = n
        self.counters["uwb_range_nlos"] += n
        return keep

    def _uwb_ranges(self, stamp: float, A: np.ndarray, r: np.ndarray) -> int:
        """Sequential scalar range updates; returns how many ranges were used."""
        lag = self._lag(stamp)
        sig = self._range_sigma(r)
        keep = self._nlos_screen(lag, A, r, sig)
        # the tag's lever arm: its small dependence on yaw (through tilt x offset) is left out of H
        lever = self._R @ self._m_tag
        used = 0
        for k in np.flatnonzero(keep):
            x = self._ekf.x
            p = x[IP:IP + 3] - lag * x[IV:IV + 3] + lever  # the tag, not the body origin
            d = p - A[k]
            dist = math.sqrt(float(d @ d))
            if dist < 1e-3:
                self.counters["numerical"] += 1
                continue
            H = np.zeros((1, NX))
            u = d / dist
            H[0, IP:IP + 3] = u
            H[0, IV:IV + 3] = -lag * u
            ok = self._gated_update(np.array([r[k]]), np.array([dist]), H, np.array([[sig[k] ** 2]]))
            if ok:
                used += 1
                self.counters["uwb_range_used"] += 1
            elif ok is False:
                self.counters["uwb_range_gated"] += 1
        if len(r) >= 3:  # the debug fix (state/uwb_fix) is solved only when last_fix() asks for it
            self._pending_fix = (stamp, A, r, float(self._ekf.x[IP + 2]))
        return used

    def _uwb_fix(self, stamp: float, A: np.ndarray, r: np.ndarray) -> int:
        """The trilateration fix as one position update; returns the number of ranges it used (0 if gated)."""
        lag = self._lag(stamp)
        keep = self._nlos_screen(lag, A, r, self._range_sigma(r))
        x = self._ekf.x
        if self._epoch_nlos > len(r) - 3:  # too few ranges left for a fix: not a sign of divergence
            self._epoch_nlos = len(r)
            self.counters["uwb_fix_failed"] += 1
            return 0
        fix = self._fix(stamp, A[keep], r[keep], float(x[IP + 2]))
        if fix is None or not fix.ok:
            self.counters["uwb_fix_failed"] += 1
            return 0
        n = fix.dim
        x = self._ekf.x
        H = np.zeros((n, NX))
        for k in range(n):
            H[k, IP + k] = 1.0
            H[k, IV + k] = -lag
        hx = x[IP:IP + n] - lag * x[IV:IV + n]
        ok = self._gated_update(fix.position[:n].copy(), hx, H, fix.cov)
        if ok:
            self.counters["uwb_fix_used"] += 1
        elif ok is False:
            self.counters["uwb_fix_gated"] += 1
        return len(r) if ok else 0

    def _zaru_update(self, dt: float) -> None:
        """Zero angular rate update: the world yaw rate the last sample gives with the bias removed,
        yaw_rate = (q sin(roll) + (r - b_g) cos(roll)) / cos(pitch), is measured as 0 with the gyro's white
        noise over one sample, sigma = density / sqrt(dt). A vehicle turned on the ground is gated."""
        H = np.zeros((1, NX))
        H[0, IBG] = self._dyaw_dbg
        sigma2 = self.params.gyro_noise_density**2 / max(dt, 1e-4)
        ok = self._gated_update(np.zeros(1), np.array([self._yaw_rate]), H, np.array([[sigma2]]))
        if ok:
            self.counters["zaru_used"] += 1
        elif ok is False:
            self.counters["zaru_gated"] += 1

    def _ahrs_update(self, ahrs_yaw: float) -> None:
        """The AHRS yaw (rad) at the last IMU sample as a measurement of yaw + bahrs."""
        p, ekf = self.params, self._ekf
        x = ekf.x
        H = np.zeros((1, NX))
        H[0, IYAW] = H[0, IAHRS] = 1.0
        ok = self._gated_update(np.array([ahrs_yaw]), np.array([x[IYAW] + x[IAHRS]]), H,
                                np.array([[p.ahrs_yaw_noise**2]]), angle_row=0)
        if ok:
            self.counters["ahrs_used"] += 1
            self._ahrs_gated_run = 0
            return
        if ok is None:
            return
        self.counters["ahrs_gated"] += 1
        self._ahrs_gated_run += 1
        if self._ahrs_gated_run >= p.ahrs_reference_after:
            # the AHRS jumped (re-referenced, or a magnetic disturbance): its offset starts again from here,
            # as uncertain as at switch-on, and no longer correlated with the rest of the state
            ekf.x[IAHRS] = wrap_angle(ahrs_yaw - float(x[IYAW]))
            ekf.P[IAHRS, :] = 0.0
            ekf.P[:, IAHRS] = 0.0
            ekf.P[IAHRS, IAHRS] = p.init_yaw_sigma**2
            self._ahrs_gated_run = 0
            self.counters["ahrs_rereferenced"] += 1

    def _sonar_update(self, stamp: float, h: float) -> bool:
        p = self.params
        lag = self._lag(stamp)
        x = self._ekf.x
        zpred = x[IP + 2] - lag * x[IV + 2]
        H = np.zeros((1, NX))
        H[0, IP + 2] = 1.0
        H[0, IV + 2] = -lag
        R = np.array([[p.sonar_sigma**2 + self._ground_offset_var]])
        z = np.array([h + self._ground_offset])
        ok = self._gated_update(z, np.array([zpred]), H, R)
        if ok:
            self.counters["sonar_used"] += 1
            self._step_candidates.clear()
            return True
        if ok is None:
            return False
        innov = float(z[0] - zpred)
        if abs(innov) <= p.sonar_step:
            self.counters["sonar_gated"] += 1
            return False
        # a jump in the range: an obstacle edge passing under the vehicle (or a spike). Only a new ground
        # level that several consecutive samples agree on re-references the sonar.
        self.counters["sonar_step_pending"] += 1
        self._step_candidates.append(float(zpred) - h)
        cand = self._step_candidates
        if max(cand) - min(cand) > p.sonar_step:
            del cand[:-1]
        if len(cand) >= p.sonar_step_confirm:
            off = float(np.median(cand))
            if abs(off) < p.sonar_step:  # back over the floor: the absolute reference again
                self._ground_offset, self._ground_offset_var = 0.0, 0.0
            else:  # over an obstacle: relative altitude, as uncertain as the altitude was when it began
                self._ground_offset = off
                # (its error is the altitude error then plus about one sample's noise, from the median)
                self._ground_offset_var = float(self._ekf.P[IP + 2, IP + 2]) + p.sonar_sigma**2
            self.counters["sonar_steps"] += 1
            cand.clear()
        return False

    def _try_init(self, stamp: float, A: np.ndarray, r: np.ndarray) -> bool:
        p = self.params
        z0 = self._sonar_alt if self._sonar_alt is not None else p.init_altitude
        fix = self._fix(stamp, A, r, z0)
        if fix is None or not fix.ok or self._ahrs_yaw is None:
            return False
        if math.sqrt(max(fix.cov[0, 0], fix.cov[1, 1])) > p.init_max_pos_sigma:
            return False
        x = np.zeros(NX)
        x[IP:IP + 3] = fix.position
        x[IYAW] = wrap_angle(self._ahrs_yaw)
        P = np.zeros((NX, NX))
        n = fix.dim
        P[IP:IP + n, IP:IP + n] = fix.cov
        if n == 2:
            P[IP + 2, IP + 2] = p.sonar_sigma**2 if self._sonar_alt is not None else p.init_z_sigma**2
        for k in range(3):
            P[IV + k, IV + k] = p.init_vel_sigma**2
            P[IBA + k, IBA + k] = p.init_accel_bias_sigma**2
        # yaw starts at the AHRS's, so its error is minus the AHRS offset's: yaw + bahrs is known to the
        # AHRS's white noise, each alone to init_yaw_sigma
        P[IYAW, IYAW] = p.init_yaw_sigma**2 + p.ahrs_yaw_noise**2
        P[IAHRS, IAHRS] = p.init_yaw_sigma**2
        P[IYAW, IAHRS] = P[IAHRS, IYAW] = -p.init_yaw_sigma**2
        P[IBG, IBG] = p.init_gyro_bias_sigma**2
        self._ekf.x, self._ekf.P = x, P
        self.initialized = True
        return True

    def _reset_from_fix(self, stamp: float, A: np.ndarray, r: np.ndarray, velocity: bool = True) -> bool:
        """Most of what UWB said was gated for a while: the estimate walked off. Restart from a fix."""
        p = self.params
        fix = self._fix(stamp, A, r, float(self._ekf.x[IP + 2]))
        if fix is None or not fix.ok or math.sqrt(max(fix.cov[0, 0], fix.cov[1, 1])) > p.init_max_pos_sigma:
            return False
        ekf = self._ekf
        n = fix.dim
        ekf.x[IP:IP + n] = fix.position[:n]
        rows = list(range(IP, IP + n)) + (list(range(IV, IV + 3)) if velocity else [])
        for i in rows:
            ekf.P[i, :] = 0.0
            ekf.P[:, i] = 0.0
        ekf.P[IP:IP + n, IP:IP + n] = fix.cov
        if velocity:
            for k in range(3):
                ekf.P[IV + k, IV + k] = p.init_vel_sigma**2
        self._uwb_bad_epochs = 0
        self.counters["uwb_resets"] += 1
        return True
