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

STATE_NAMES = ("px", "py", "pz", "vx", "vy", "vz", "yaw", "bax", "bay", "baz", "bgz", "bahrs", "gnd")
NX = len(STATE_NAMES)
IP, IV, IYAW, IBA, IBG, IAHRS, IGND = 0, 3, 6, 7, 10, 11, 12
assert IV == IP + 3  # position and velocity are one contiguous 6-block (the NLOS screen's P6)

COUNTER_NAMES = (
    "imu", "imu_out_of_order", "imu_jump", "imu_resync", "imu_bad", "imu_gap", "imu_before_init",
    "uwb_epochs", "uwb_bad", "uwb_unknown_anchor", "uwb_bad_range", "uwb_before_init",
    "uwb_range_used", "uwb_range_gated", "uwb_range_nlos", "uwb_fix_used", "uwb_fix_gated", "uwb_fix_failed", "uwb_resets",
    "uwb_reacquired",
    "sonar_used", "sonar_gated", "sonar_bad", "sonar_steps", "sonar_step_pending", "sonar_tilted",
    "sonar_before_init", "sonar_out_of_span", "sonar_floor_returns", "sonar_z_resets", "sonar_ground_resets",
    "slam_used", "slam_gated", "slam_bad", "slam_too_old", "slam_before_init", "slam_corrections",
    "ahrs_used", "ahrs_gated", "ahrs_rereferenced",
    "ground_readings", "zaru_used", "zaru_gated", "ground_used", "ground_entered", "ground_resets", "lift_offs",
    "numerical",
)


@dataclass
class EstimatorState:
    """The estimate at ``stamp`` (s, sim time): world ENU, SI units.

    covariance is the full NX x NX (13 x 13) covariance in STATE_NAMES order; roll and pitch are the AHRS's, passed
    through (not in the covariance). ground_level is the estimated height above the floor of the surface under the
    sonar (m, the state `gnd`: 0 over the floor); on_ground whether the vehicle stands on the floor (contact).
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
    ground_level: float = 0.0
    on_ground: bool = False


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
# the floor's height under the sonar when over it (m): 0 to a tenth of a millimetre, so that the published
# covariance stays positive definite
FLOOR_SIGMA = 1e-4


def _finite(*values) -> bool:
    return all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values)


class Estimator:
    """Drive it with on_imu / on_uwb / on_sonar / on_slam_pose in stamp order (slam/pose may lag)."""

    def __init__(self, params: EstimatorParams | None = None, sonar_mount: Sequence[float] | None = None,
                 uwb_mount: Sequence[float] | None = None, rest_height: float | None = None) -> None:
        """`sonar_mount`, `uwb_mount`: the sonar and the UWB tag in the body frame (m); `rest_height`: the body
        origin's height above the floor when the vehicle stands on it (m); defaults the vehicle's ([vehicle] in
        the config)."""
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
        self._ground_until = -math.inf  # ZARU until this stamp (the sonar read too close, on the ground)
        self._rest_height = float(VehicleParams().rest_height if rest_height is None else rest_height)
        # contact with the floor (on_ground): entered at initialisation when the sonar reads too close, and after a
        # landing; left at lift-off (the IMU) or when the sonar measures a range
        self._on_ground = False
        self._too_close_at = -math.inf  # stamp of the last 'too close' sonar reading
        self._too_close_since: float | None = None  # start of the current run of 'too close' readings
        self._quiet_since: float | None = None  # start of the current run of IMU samples at rest
        self._liftoff_run = 0  # consecutive IMU samples accelerating upwards while on the ground
        self._acc = np.zeros(3)  # world acceleration of the last prediction (m/s^2, bias removed)
        self._dz_sum = 0.0  # the vertical motion integrated so far (m): sum of the predicted increments
        # the ground-level track (docs/estimator.md, "Sonar"): the last sonar sample fused, (stamp, h, D_z, gnd)
        self._sonar_ref: tuple[float, float, float, float] | None = None
        self._pending: list[tuple[float, float, float, float]] = []  # samples of a jump, until the range settles
        self._surface: deque[tuple[float, float]] = deque()  # (stamp, gnd) since the surface last moved
        self._gated_run: list[float] = []  # innovations of consecutive gated samples the ground does not explain
        self._over_floor = True  # the surface under the sonar is the floor (gnd = 0): a vehicle starts over it
        # (stamp, D_x, D_y, D_yaw) after each prediction: the motion integrated so far (m, m, rad unwrapped)
        self._motion: deque[tuple[float, float, float, float]] = deque()
        self._sonar_alt: float | None = None  # last tilt-compensated sonar altitude (before init)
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
        self._imu_ground_evidence(stamp, wl)
        if p.ground_zaru and self._on_ground and stamp <= self._ground_until:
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
        # a measured range: the sonar is at least its minimum range above a surface, the vehicle is not standing
        self._too_close_since = None
        self._ground_until = -math.inf
        if self._on_ground:
            self._leave_ground()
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
        """The down-looking sonar read closer than its minimum range at stamp (s): something is within ~0.2 m
        under the body, the floor or a table top passing under it in flight (map2_obstacles).

        It is contact with the floor (on_ground) at initialisation (standing where it was switched on: its legs
        put the sonar ~5 cm over the floor), and after a landing when, for ground_confirm s, it has read too
        close, the IMU has been at rest and the altitude estimate is within ground_max_height of the rest height
        (or below it). On the ground every such reading fuses 'z = rest height, v = 0', and until stamp +
        ground_hold every IMU sample also fuses 'yaw rate = 0' (a zero angular rate update: the gyro bias)."""
        try:
            stamp = float(stamp)
        except (TypeError, ValueError):
            self.counters["sonar_bad"] += 1
            return
        if not math.isfinite(stamp):
            self.counters["sonar_bad"] += 1
            return
        self.counters["ground_readings"] += 1
        self._too_close_at = stamp
        if self._too_close_since is None:
            self._too_close_since = stamp
        self._ground_until = max(self._ground_until, stamp + self.params.ground_hold)
        if not self.initialized:
            return
        if not self._on_ground and (self._landed(stamp) or self._below_floor()):
            self._enter_ground()
        if self._on_ground:
            self._ground_update()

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
            accel_bias=x[IBA:IBA + 3].copy(), gyro_bias=float(x[IBG]), ground_level=float(x[IGND]),
            on_ground=self._on_ground,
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
        """Estimated height (m) above the floor of the surface under the sonar (the state gnd; 0 = the floor)."""
        return float(self._ekf.x[IGND])

    @property
    def on_ground_now(self) -> bool:
        """Whether the vehicle stands on the floor (contact), as the estimator judges it."""
        return self._on_ground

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
        self._acc = acc
        xn = x.copy()
        step = x[IV:IV + 3] * dt + 0.5 * dt * dt * acc
        self._dz_sum += float(step[2])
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

    def _gated_update(self, z, hx, H, R, angle_row: int | None = None, gate: bool = True,
                      only: int | None = None) -> bool | None:
        """Mahalanobis-gated EKF update through filterpy. True used, False gated, None numerical failure.
        gate=False: a constraint decided elsewhere, always applied. only=i: a Schmidt ('consider') update that
        corrects state i alone, the others' uncertainty taken into account but their values left as they are
        (the gain's other rows zero; the Joseph form keeps P consistent for any gain)."""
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
        if gate and d2 > self._gate[len(y)]:
            return False
        x0, P0 = ekf.x.copy(), ekf.P.copy()
        if only is not None:
            K = np.zeros((NX, len(y)))
            K[only] = (P0 @ H.T)[only] @ np.linalg.inv(S)
            IKH = _EYE - K @ H
            ekf.x = x0 + K @ y
            ekf.P = IKH @ P0 @ IKH.T + K @ R @ K.T
        elif angle_row is None:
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
        # the a-posteriori variance factor: ranges that fit worse than their sigmas say (an NLOS bias the screen
        # let through, a multipath) loosen the fix by chi2 / dof; never tighten it
        scale = max(1.0, fix.chi2 / fix.dof) if fix.dof > 0 else 1.0
        ok = self._gated_update(fix.position[:n].copy(), hx, H, fix.cov * scale)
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

    # ---------------------------------------------------------------------------- the sonar and the ground
    def _sonar_update(self, stamp: float, h: float) -> bool:
        """A measured height h (m) of the body origin above the surface under the sonar (tilt-compensated).

        The ground-level track first decides whether a change of h since the last sample fused (the reference)
        is the vehicle's own vertical motion or the surface's: the change the vehicle's motion does not explain,
            u = (D_z - D_z,ref) - (h - h_ref) - (gnd - gnd_ref)
        with D_z the vertical motion the filter integrated from the IMU (measurement corrections left out), is
        zero but for noise while the surface stays the same, whatever the vehicle does and however wrong its
        altitude estimate is. A u beyond the noise (sonar_edge_sigma stds, at least sonar_step) starts a jump;
        the samples of the jump are not fused until the range has settled (two consecutive samples agree), and
        then a settled u that is still beyond the noise is an edge of the surface below: gnd += u, and the
        sample becomes the reference. An edge that brings gnd back to within the noise of 0, or below it, is
        the floor again (gnd = 0 fused, which also corrects z through their correlation). Then the sample is
        fused as h = pz - gnd (_fuse_sonar).

        The reference is the last sample fused (or the edge's): measured from an older one, an error of the
        estimated vertical speed would add up to false edges (a ratchet of the ground level). So an edge the
        sonar's cone slides over in pieces each short of sonar_step is not seen as one here; over anything but
        the floor _fuse_sonar gives such pieces to the ground level, not to z."""
        x = self._ekf.x
        lag = self._lag(stamp)
        sample = (stamp, h, self._dz_sum - lag * float(x[IV + 2]), float(x[IGND]))
        ref = self._sonar_ref
        if ref is not None:
            u, sigma = self._unexplained(ref, sample)
            thr = max(self.params.sonar_step, self.params.sonar_edge_sigma * sigma)
            if self._pending or abs(u) > thr:
                if not self._settled(sample):
                    return False
                self._pending.clear()
                if abs(u) > thr:
                    self._edge(u, sigma, thr)  # (may replace the state array: read it again)
                    sample = (*sample[:3], float(self._ekf.x[IGND]))
                    # the edge took up the change: later samples are measured from here, fused or gated
                    self._sonar_ref = sample
        return self._fuse_sonar(sample, lag)

    def _unexplained(self, a: tuple, b: tuple) -> tuple[float, float]:
        """(u, sigma) between two sonar samples (stamp, h, D_z, gnd): the change of the surface under the sonar
        that the vehicle's own integrated motion does not explain (m), and its std when the surface did not
        change: two samples' noise and how far the predicted motion can be off over their interval."""
        P = self._ekf.P
        dt = max(b[0] - a[0], 0.0)
        u = (b[2] - a[2]) - (b[1] - a[1]) - (b[3] - a[3])
        var = (2.0 * self.params.sonar_sigma**2 + float(P[IV + 2, IV + 2]) * dt * dt
               + 0.25 * float(P[IBA + 2, IBA + 2]) * dt**4 + self.params.accel_noise_density**2 * dt**3 / 3.0)
        return u, math.sqrt(var)

    def _settled(self, sample: tuple) -> bool:
        """During a jump: whether the range has settled at `sample` (it agrees with the one before, or the jump
        has lasted sonar_settle_time)."""
        pend = self._pending
        pend.append(sample)
        self.counters["sonar_step_pending"] += 1
        if len(pend) >= 2:
            v, sigma = self._unexplained(pend[-2], pend[-1])
            if abs(v) <= self.params.sonar_settle_sigma * sigma:
                return True
        return sample[0] - pend[0][0] >= self.params.sonar_settle_time

    def _edge(self, u: float, sigma: float, thr: float) -> None:
        """An edge of the surface under the sonar: the ground level moves by u (m), known to sigma."""
        ekf = self._ekf
        ekf.x[IGND] += u
        ekf.P[IGND, IGND] += sigma * sigma
        self._over_floor = False
        self._surface.clear()
        self.counters["sonar_steps"] += 1
        self._gated_run.clear()
        if self._at_floor_level(thr):
            self._floor_return()

    def _surface_flat(self, stamp: float) -> bool:
        """Whether the surface under the sonar (not the floor) has stayed within sonar_step / 2 for the last
        sonar_flat_time s: it is then a flat top (a desk's), not an edge the cone is sliding over. (The history
        is cut where it stops being within that band of the present level.)"""
        hist = self._surface
        lo = hi = float(self._ekf.x[IGND])
        keep = 0  # the newest entries within the band
        for _, g in reversed(hist):
            lo, hi = min(lo, g), max(hi, g)
            if hi - lo > 0.5 * self.params.sonar_step:
                break
            keep += 1
        while len(hist) > keep:
            hist.popleft()
        return bool(hist) and stamp - hist[0][0] >= self.params.sonar_flat_time

    def _floor_return(self) -> None:
        """Back at the floor's height: the step has ended. The floor is known exactly, and what the filter learnt
        about gnd over the step (correlated with z) corrects z as well."""
        H = np.zeros((1, NX))
        H[0, IGND] = 1.0
        self._gated_update(np.zeros(1), np.array([self._ekf.x[IGND]]), H, np.array([[1e-8]]), gate=False)
        self._set_floor()
        self.counters["sonar_floor_returns"] += 1

    def _fuse_sonar(self, sample: tuple, lag: float) -> bool:
        """h = pz - gnd (with the sample's lag), gated. Over the floor (gnd = 0 exactly) it
        corrects the altitude and what is correlated with it. Over something else it corrects the ground level
        alone (a Schmidt update: z's uncertainty is in the innovation's, z is left to the IMU and UWB): the
        sonar's cone sliding over an edge in pieces each short of an edge then moves the ground level, not z
        and v_z, and a ground level that comes back to the floor's is the floor (with what gnd learnt over
        the surface correcting z through their correlation, as at an edge). A run of gated samples that agree
        with each other while the ground track says the surface has not changed means the altitude estimate
        is off: after sonar_reset_after of them it restarts from the sonar."""
        p = self.params
        x = self._ekf.x
        h = sample[1]
        H = np.zeros((1, NX))
        H[0, IP + 2] = 1.0
        H[0, IV + 2] = -lag
        if not self._over_floor:  # over the floor gnd is exactly 0: nothing may move it
            H[0, IGND] = -1.0
        hx = float(x[IP + 2] - lag * x[IV + 2] - x[IGND])
        only = None if self._over_floor or self._surface_flat(sample[0]) else IGND
        ok = self._gated_update(np.array([h]), np.array([hx]), H, np.array([[p.sonar_sigma**2]]), only=only)
        if ok:
            self.counters["sonar_used"] += 1
            self._gated_run.clear()
            if not self._over_floor:
                if self._at_floor_level(p.sonar_step):
                    self._floor_return()
                else:
                    self._surface.append((sample[0], float(self._ekf.x[IGND])))
            self._sonar_ref = (*sample[:3], float(self._ekf.x[IGND]))
            return True
        if ok is None:
            return False
        self.counters["sonar_gated"] += 1
        if self._sonar_ref is None:
            self._sonar_ref = sample
        run = self._gated_run
        run.append(h - hx)
        if max(run) - min(run) > p.sonar_step:
            del run[:-1]
        if len(run) < p.sonar_reset_after:
            return False
        ekf = self._ekf
        iz = IP + 2
        if self._over_floor:
            # over the floor the surface has not changed (no edge) but the estimate disagrees with it: z
            # restarts from the sonar
            self._restart_from_sonar(iz, IGND, float(h + ekf.x[IGND] + lag * ekf.x[IV + 2]))
            self.counters["sonar_z_resets"] += 1
        else:
            # over something (gnd > 0) the sonar agrees with itself but not with z - gnd: the surface's level
            # is what is off (it was measured through a step, and a step the sonar's cone slides over is
            # half-taken for a while), not z, which the IMU and UWB hold: the ground level restarts from the
            # sonar; at the floor's level it is the floor
            self._restart_from_sonar(IGND, iz, float(ekf.x[iz] - lag * ekf.x[IV + 2] - h))
            self.counters["sonar_ground_resets"] += 1
            if self._at_floor_level(p.sonar_step):
                self._set_floor()
        run.clear()
        self._sonar_ref = (*sample[:3], float(ekf.x[IGND]))
        return False

    def _restart_from_sonar(self, i: int, j: int, value: float) -> None:
        """State i (z or gnd) restarts at `value`, read off the sonar (h = z - gnd) against state j (the other
        one): x_i = x_j +/- h, so it is correlated with everything as x_j is, and as uncertain as x_j and the
        sonar together. (Correlated with x_j alone and the rest zeroed, P need not stay positive semi-definite:
        a later update then drove a variance negative.)"""
        P = self._ekf.P
        self._ekf.x[i] = value
        P[i, :] = P[j, :]
        P[:, i] = P[:, j]
        P[i, i] = self.params.sonar_sigma**2 + P[j, j]

    def _at_floor_level(self, thr: float) -> bool:
        """The ground level is within max(thr, 3 sigma) of the floor, or below it (nothing stands lower than the
        floor: a level below it is what a step down measured across a sloped or half-seen edge leaves)."""
        P = self._ekf.P
        return float(self._ekf.x[IGND]) <= max(thr, 3.0 * math.sqrt(float(P[IGND, IGND])))

    def _set_floor(self) -> None:
        """The surface under the sonar is the floor: gnd = 0 (to FLOOR_SIGMA, uncorrelated with the rest)."""
        P = self._ekf.P
        self._ekf.x[IGND] = 0.0
        P[IGND, :] = 0.0
        P[:, IGND] = 0.0
        P[IGND, IGND] = FLOOR_SIGMA**2
        self._over_floor = True
        self._surface.clear()

    def _imu_ground_evidence(self, stamp: float, w: list[float]) -> None:
        """After each prediction: whether the IMU is at rest (for a landing), and lift-off from the ground."""
        p = self.params
        a = self._acc
        if math.sqrt(float(a @ a)) < p.ground_max_accel and max(map(abs, w)) < p.ground_max_rate:
            if self._quiet_since is None:
                self._quiet_since = stamp
        else:
            self._quiet_since = None
        if self._on_ground:
            self._liftoff_run = self._liftoff_run + 1 if a[2] > p.takeoff_accel else 0
            if self._liftoff_run >= p.takeoff_samples:
                self._leave_ground()

    def _landed(self, stamp: float) -> bool:
        """Contact with the floor: for ground_confirm s the sonar has read too close and the IMU has been at
        rest, and the altitude estimate is near the rest height or below it (a fall whose impact the IMU clipped
        leaves it anywhere below)."""
        p = self.params
        held = p.ground_confirm
        return (float(self._ekf.x[IP + 2]) < self._rest_height + p.ground_max_height
                and self._too_close_since is not None and stamp - self._too_close_since >= held
                and self._quiet_since is not None and stamp - self._quiet_since >= held)

    def _below_floor(self) -> bool:
        """Too close, over the floor and clearly below the rest height (two ground_z_sigma): the body cannot be
        lower than standing on the floor, so it stands on it (a touch-down's deceleration lasts a few ms, and an
        IMU sampling at 200 Hz can miss it: the estimate would sink on at the descent rate)."""
        return self._over_floor and float(self._ekf.x[IP + 2]) < self._rest_height - 2.0 * self.params.ground_z_sigma

    def _enter_ground(self) -> None:
        """The vehicle stands on the floor: gnd = 0; z and v restart at the rest height and 0 when the estimate
        is far from that, and are then held there by _ground_update."""
        p = self.params
        ekf = self._ekf
        x, P = ekf.x, ekf.P
        self._on_ground = True
        self.counters["ground_entered"] += 1
        self._sonar_ref = None
        self._pending.clear()
        self._gated_run.clear()
        self._set_floor()
        i = IP + 2
        far = abs(float(x[i]) - self._rest_height) > 3.0 * math.sqrt(float(P[i, i]) + p.ground_z_sigma**2)
        for k in range(3):
            far = far or abs(float(x[IV + k])) > 3.0 * math.sqrt(float(P[IV + k, IV + k]) + p.ground_vel_sigma**2)
        if far:
            for j in (i, IV, IV + 1, IV + 2):
                P[j, :] = 0.0
                P[:, j] = 0.0
            x[i] = self._rest_height
            x[IV:IV + 3] = 0.0
            P[i, i] = p.ground_z_sigma**2
            for k in range(3):
                P[IV + k, IV + k] = p.ground_vel_sigma**2
            self.counters["ground_resets"] += 1

    def _ground_update(self) -> None:
        """Standing on the floor: z = rest height (ground_z_sigma) and v = 0 (ground_vel_sigma), not gated (the
        contact was decided from the sonar and the IMU); UWB can then move neither z nor the velocity."""
        p = self.params
        x = self._ekf.x
        H = np.zeros((4, NX))
        H[0, IP + 2] = 1.0
        for k in range(3):
            H[1 + k, IV + k] = 1.0
        R = np.diag([p.ground_z_sigma**2] + [p.ground_vel_sigma**2] * 3)
        hx = np.array([x[IP + 2], x[IV], x[IV + 1], x[IV + 2]], dtype=float)
        if self._gated_update(np.array([self._rest_height, 0.0, 0.0, 0.0]), hx, H, R, gate=False):
            self.counters["ground_used"] += 1

    def _leave_ground(self) -> None:
        self._on_ground = False
        self._liftoff_run = 0
        self.counters["lift_offs"] += 1

    def _try_init(self, stamp: float, A: np.ndarray, r: np.ndarray) -> bool:
        p = self.params
        # the sonar reading too close at switch-on: standing on the floor, the body origin at the rest height
        ground = self._too_close_since is not None
        z0 = self._rest_height if ground else (self._sonar_alt if self._sonar_alt is not None else p.init_altitude)
        fix = self._fix(stamp, A, r, z0)
        if fix is None or not fix.ok or self._ahrs_yaw is None:
            return False
        if math.sqrt(max(fix.cov[0, 0], fix.cov[1, 1])) > p.init_max_pos_sigma:
            return False
        x = np.zeros(NX)
        x[IP:IP + 3] = fix.position
        if ground:
            x[IP + 2] = z0
        x[IYAW] = wrap_angle(self._ahrs_yaw)
        P = np.zeros((NX, NX))
        n = fix.dim
        P[IP:IP + n, IP:IP + n] = fix.cov
        if ground:
            P[IP + 2, :] = P[:, IP + 2] = 0.0
            P[IP + 2, IP + 2] = p.ground_z_sigma**2
        elif n == 2:
            P[IP + 2, IP + 2] = p.sonar_sigma**2 if self._sonar_alt is not None else p.init_z_sigma**2
        for k in range(3):
            P[IV + k, IV + k] = (p.ground_vel_sigma if ground else p.init_vel_sigma)**2
            P[IBA + k, IBA + k] = p.init_accel_bias_sigma**2
        # yaw starts at the AHRS's, so its error is minus the AHRS offset's: yaw + bahrs is known to the
        # AHRS's white noise, each alone to init_yaw_sigma
        P[IYAW, IYAW] = p.init_yaw_sigma**2 + p.ahrs_yaw_noise**2
        P[IAHRS, IAHRS] = p.init_yaw_sigma**2
        P[IYAW, IAHRS] = P[IAHRS, IYAW] = -p.init_yaw_sigma**2
        P[IBG, IBG] = p.init_gyro_bias_sigma**2
        P[IGND, IGND] = FLOOR_SIGMA**2  # gnd = 0: a vehicle starts over the floor
        self._ekf.x, self._ekf.P = x, P
        self.initialized = True
        self._on_ground = ground
        if ground:
            self.counters["ground_entered"] += 1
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
