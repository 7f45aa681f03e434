"""The estimator EKF against synthetic flights (estimator_synthetic.py): accuracy, consistency, robustness."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from estimator_synthetic import ANCHOR_IDS, ANCHORS, TAG_OFFSET, ScenarioConfig, make_scenario, run
from scipy.stats import chi2

from quadscout.common.config import VehicleParams
from quadscout.common.geometry import wrap_angle
from quadscout.services.estimator.ekf import NX, STATE_NAMES, Estimator
from quadscout.services.estimator.params import EstimatorParams

MODES = ("ranges", "trilateration")
RMSE_LIMIT = {"ranges": 0.10, "trilateration": 0.15}


@cache
def _flight(mode: str, nlos: bool, slam: bool, seed: int = 1, duration: float = 60.0, dropout=None):
    cfg = ScenarioConfig(seed=seed, nlos=nlos, slam=slam, duration=duration, uwb_dropout=dropout)
    sc = make_scenario(cfg)
    est = Estimator(EstimatorParams(uwb_mode=mode))
    return sc, est, run(est, sc)


def _started(mode="ranges", seconds=5.0, seed=2):
    """An estimator that has flown the first seconds of a synthetic flight (UWB + IMU + sonar)."""
    sc = make_scenario(ScenarioConfig(seed=seed, duration=seconds, slam=False))
    est = Estimator(EstimatorParams(uwb_mode=mode))
    run(est, sc)
    return sc, est


# ------------------------------------------------------------------------------------------------ accuracy
@pytest.mark.parametrize("nlos", [False, True])
@pytest.mark.parametrize("mode", MODES)
def test_horizontal_rmse_uwb_imu_only(mode, nlos):
    """No slam/pose: the position comes from UWB + IMU alone (sigma_uwb = 0.1 m), NLOS spots and outliers."""
    _, est, res = _flight(mode, nlos, False)
    rmse = res.horizontal_rmse(t0=1.0)
    assert rmse <= RMSE_LIMIT[mode], rmse
    assert res.t[0] < 0.05  # started from the first UWB epoch
    if nlos:
        c = est.counters
        gated = c["uwb_range_gated"] + c["uwb_fix_gated"] + c["uwb_fix_failed"]
        assert gated > 0


@pytest.mark.parametrize("mode", MODES)
def test_yaw_held_by_slam_pose(mode):
    _, est, res = _flight(mode, True, True)
    assert math.degrees(res.yaw_rmse(t0=1.0)) <= 2.0
    assert res.horizontal_rmse(t0=1.0) <= RMSE_LIMIT[mode]
    assert est.counters["slam_used"] > 0.95 * (est.counters["slam_used"] + est.counters["slam_gated"])


def test_yaw_without_slam_pose_is_worse_but_bounded():
    """Without slam/pose yaw comes from the gyro and, with motion, from UWB + accelerations: it must stay
    within a few degrees (the AHRS's 4 deg start error is partly corrected) and not drift away."""
    _, _, res = _flight("ranges", False, False)
    assert math.degrees(res.yaw_rmse(t0=1.0)) < 8.0
    err_end = abs(math.degrees(float(res.yaw[-1] - res.true_yaw[-1])))
    assert err_end < 8.0


def test_altitude_over_the_box():
    """The sonar sees a 0.2 m box twice per lap; re-referencing keeps the altitude right over it."""
    sc, est, res = _flight("ranges", False, False)
    z_rmse = float(np.sqrt(np.mean((res.pos[:, 2] - res.true_pos[:, 2]) ** 2)))
    assert z_rmse < 0.03, z_rmse
    assert np.max(np.abs(res.pos[:, 2] - res.true_pos[:, 2])) < 0.1
    assert est.counters["sonar_steps"] >= 2 and est.counters["sonar_steps"] % 2 == 0
    assert est.ground_offset == 0.0  # the flight ends over the floor


def test_sonar_without_step_check_would_be_wrong():
    """Control for the test above: the box really is under the path (a naive sonar update would see it)."""
    from estimator_synthetic import ground_height

    sc = make_scenario(ScenarioConfig(seed=1))
    over = [ground_height(x, y) > 0 for x, y in sc.pos[:, :2]]
    assert 0.01 < np.mean(over) < 0.3


# ------------------------------------------------------------------------------------------------ consistency
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("slam", [False, True])
def test_nees_within_95_percent_bounds(mode, slam):
    """Average NEES of position + velocity + yaw (7 dof) over three 60 s flights with NLOS, within the
    two-sided 95 % chi-square bounds of that average. Sampled every 5 s: the errors are correlated in time
    (the AHRS tilt error has a 10 s correlation time), and the bounds assume independent samples."""
    dof = 7
    samples = []
    for seed in (1, 2, 3):
        _, _, res = _flight(mode, True, slam, seed=seed)
        nees = res.nees()
        step = 1000  # 5 s at 200 Hz
        samples.extend(nees[step::step])
    k = len(samples)
    lo, hi = chi2.ppf(0.025, k * dof) / k, chi2.ppf(0.975, k * dof) / k
    avg = float(np.mean(samples))
    assert lo <= avg <= hi, (avg, lo, hi)


# ------------------------------------------------------------------------------------------------ dropouts
@pytest.mark.parametrize("mode", MODES)
def test_two_second_uwb_dropout(mode):
    t0, t1 = 30.0, 32.0
    _, est, res = _flight(mode, False, False, duration=40.0, dropout=(t0, t1))
    err = res.horizontal_error()
    during = (res.t >= t0) & (res.t < t1 + 0.1)
    assert err[during].max() < 0.5, err[during].max()
    before = err[(res.t > 5.0) & (res.t < t0)]
    after = err[res.t >= t1 + 1.0]
    assert after.max() < max(3.0 * np.sqrt(np.mean(before**2)), 0.2), after.max()
    # and the covariance said so: it grew during the dropout and shrank after
    sig = np.sqrt(res.P[:, 0, 0] + res.P[:, 1, 1])
    k0, k1 = np.searchsorted(res.t, t0), np.searchsorted(res.t, t1)
    assert sig[k1 - 1] > 3 * sig[k0 - 1]
    assert sig[np.searchsorted(res.t, t1 + 1.0)] < 2 * sig[k0 - 1]


def test_long_outage_degrades_and_recovers():
    """20 s without UWB (IMU + sonar only): the covariance grows, the filter stays finite, and it recovers
    within 2 s of UWB coming back."""
    t0, t1 = 15.0, 35.0
    _, est, res = _flight("ranges", False, False, duration=45.0, dropout=(t0, t1))
    assert np.all(np.isfinite(res.pos)) and np.all(np.isfinite(res.P))
    sig = np.sqrt(res.P[:, 0, 0])
    k0, k1 = np.searchsorted(res.t, t0), np.searchsorted(res.t, t1)
    assert np.all(np.diff(sig[k0:k1]) >= -1e-12)  # monotone growth without measurements
    assert sig[k1 - 1] > 1.0
    err = res.horizontal_error()
    assert err[res.t >= t1 + 2.0].max() < 0.25
    # the outage error was honest: within 3 sigma of what the filter claimed at its end
    assert err[k1 - 1] < 3 * np.sqrt(res.P[k1 - 1, 0, 0] + res.P[k1 - 1, 1, 1])


def test_ranges_mode_uses_one_or_two_anchors():
    """Only two anchors in view for 8 s: 'ranges' mode keeps using them (error bounded), 'trilateration'
    cannot make a fix at all."""
    sc = make_scenario(ScenarioConfig(seed=4, duration=30.0, slam=False))
    errs = {}
    for mode in MODES:
        est = Estimator(EstimatorParams(uwb_mode=mode))
        est.set_anchors(ANCHOR_IDS, ANCHORS)
        err = []
        for _, _, kind, p in sc.events:
            if kind == "imu":
                est.on_imu(*p)
                if est.initialized and 12.0 <= p[0] < 20.0:
                    k = int(round(p[0] * 200)) - 1
                    err.append(np.linalg.norm(est.state().position[:2] - sc.pos[k, :2]))
            elif kind == "uwb":
                t, ids, r = p
                if 12.0 <= t < 20.0:
                    ids, r = ids[:2], r[:2]
                est.on_uwb(t, ids, r)
            elif kind == "sonar":
                est.on_sonar(*p)
        errs[mode] = max(err)
        if mode == "trilateration":
            assert est.counters["uwb_fix_failed"] >= 75
    assert errs["ranges"] < 0.3
    assert errs["ranges"] < errs["trilateration"]


# ------------------------------------------------------------------------------------------------ gating
@pytest.mark.parametrize("mode", MODES)
def test_gating_rejects_injected_outlier(mode):
    sc, est = _started(mode)
    s0 = est.state()
    t = s0.stamp
    r = np.linalg.norm(ANCHORS - (s0.position + TAG_OFFSET), axis=1)
    if mode == "ranges":
        r_bad = r.copy()
        r_bad[3] += 2.0  # one NLOS range
        before = dict(est.counters)
        est.on_uwb(t, ANCHOR_IDS, r_bad)
        # set aside before the update as NLOS (too long: the one-sided test), or gated
        rejected = ("uwb_range_gated", "uwb_range_nlos")
        assert sum(est.counters[k] - before[k] for k in rejected) == 1
        assert est.counters["uwb_range_used"] == before["uwb_range_used"] + 5
    else:
        shifted = s0.position + np.array([1.5, 0.0, 0.0])  # a consistent but wrong fix
        r_bad = np.linalg.norm(ANCHORS - (shifted + TAG_OFFSET), axis=1)
        before = dict(est.counters)
        assert est.on_uwb(t, ANCHOR_IDS, r_bad) is False
        # the ranges that look too long are set aside as NLOS; what is left is gated or cannot make a fix
        assert est.counters["uwb_range_nlos"] > before["uwb_range_nlos"]
        rejected = ("uwb_fix_gated", "uwb_fix_failed")
        assert sum(est.counters[k] - before[k] for k in rejected) == 1
        assert np.allclose(est.state().position, s0.position)
    assert np.linalg.norm(est.state().position - s0.position) < 0.05
    # a slam/pose 1 m off, and a sonar spike, are gated too
    cov = np.diag([0.03**2, 0.03**2, 0.01**2])
    assert est.on_slam_pose(t, s0.position[0] + 1.0, s0.position[1], s0.yaw, cov) is False
    assert est.counters["slam_gated"] == 1
    assert est.on_sonar(t, 2.5) is False


def test_gating_counts_match_injected_gross_outliers():
    """Gross outliers (0.5-3 m) are nearly all gated; NLOS biases of 0.3 m and more mostly."""
    sc, est, res = _flight("ranges", True, False)
    gated = est.counters["uwb_range_gated"] + est.counters["uwb_range_nlos"]
    print("rejected", gated, "injected", sc.nlos_ranges)
    # the upper bound is loose: the NLOS test (uwb_nlos_window) also sets aside the clean ranges of an anchor
    # whose latest ranges were noisy, for up to one window after them
    assert 0.6 * sc.nlos_ranges <= gated <= 2.5 * sc.nlos_ranges, (gated, sc.nlos_ranges)


def test_reset_after_persistent_rejection():
    """If the state is knocked far off (here: by hand), gating would reject UWB forever; after
    uwb_reset_after rejected epochs the position restarts from a fix."""
    sc, est = _started("ranges")
    est._ekf.x[0] += 5.0  # simulate a wild divergence
    est._ekf.P[:3, :3] *= 0.01
    t = est.state().stamp
    for _ in range(est.params.uwb_reset_after + 1):
        t += 0.1
        est.on_imu(t, [0, 0, 9.80665], [0, 0, 0], 0.0, 0.0, 0.0)
        est.on_uwb(t, ANCHOR_IDS, np.linalg.norm(ANCHORS - (sc.pos[-1] + TAG_OFFSET), axis=1))
    assert est.counters["uwb_resets"] == 1
    assert np.linalg.norm(est.state().position[:2] - sc.pos[-1, :2]) < 0.3


# ------------------------------------------------------------------------------------------------ lifecycle
def test_not_initialised_until_a_good_fix():
    est = Estimator(EstimatorParams())
    est.set_anchors(ANCHOR_IDS, ANCHORS)
    assert not est.initialized and est.state() is None and est.last_fix() is None
    p = np.array([3.0, 4.0, 0.0])
    r = np.linalg.norm(ANCHORS - (p + VehicleParams().uwb_mount), axis=1)  # ranges are to the tag
    est.on_imu(0.0, [0, 0, 9.80665], [0, 0, 0], 0.0, 0.0, 0.3)
    est.on_uwb(0.0, ANCHOR_IDS[:2], r[:2])  # two ranges are not a fix
    assert not est.initialized
    assert est.on_slam_pose(0.0, 1, 2, 0, np.eye(3)) is False and est.counters["slam_before_init"] == 1
    est.on_uwb(0.0, ANCHOR_IDS, r)
    assert est.initialized
    s = est.state()
    assert np.allclose(s.position, p, atol=1e-6)
    assert s.yaw == pytest.approx(0.3)
    assert s.covariance.shape == (NX, NX) and len(STATE_NAMES) == NX
    stamp, fix = est.last_fix()
    assert stamp == 0.0 and fix.ok


def test_covariance_grows_without_measurements():
    _, est = _started()
    t = est.state().stamp
    var = []
    for _ in range(1000):  # 5 s of IMU only, hovering
        t += 0.005
        est.on_imu(t, [0, 0, 9.80665], [0, 0, 0], 0.0, 0.0, 0.0)
        var.append(est.state().covariance[:3, :3].trace())
    var = np.array(var)
    assert np.all(np.diff(var) > 0)
    assert 10 * var[0] < var[-1] < 100.0  # grows, sensibly (metres, not kilometres, after 5 s)


# ------------------------------------------------------------------------------------------------ bad input
def test_bad_inputs_are_rejected_and_counted():
    _, est = _started()
    s0 = est.state()
    t = s0.stamp
    c = est.counters
    r = np.linalg.norm(ANCHORS - (s0.position + TAG_OFFSET), axis=1)
    # UWB
    assert est.on_uwb(t, [99], [3.0]) is False and c["uwb_unknown_anchor"] == 1
    assert est.on_uwb(t, [10, 11], [-1.0, float("nan")]) is False and c["uwb_bad_range"] == 2
    assert est.on_uwb(t, [10, 11], [1.0]) is False and c["uwb_bad"] == 1
    assert est.on_uwb(t, None, None) is False and c["uwb_bad"] == 2
    assert est.on_uwb(float("nan"), [10], [1.0]) is False and c["uwb_bad"] == 3
    assert est.on_uwb(t, ["x", 10, 10], [1.0, r[0], r[0]]) in (True, False)
    assert c["uwb_unknown_anchor"] == 3  # "x" and the duplicate 10
    # IMU
    assert est.on_imu(t, [0, 0, 9.8], [0, 0, 0], 0, 0, 0) is False and c["imu_out_of_order"] == 1
    assert est.on_imu(t - 1.0, [0, 0, 9.8], [0, 0, 0], 0, 0, 0) is False and c["imu_out_of_order"] == 2
    assert est.on_imu(t + 0.005, [0, float("nan"), 9.8], [0, 0, 0], 0, 0, 0) is False and c["imu_bad"] == 1
    assert est.on_imu(t + 0.005, [0, 0, 9.8], [0, 0, 0], float("inf"), 0, 0) is False and c["imu_bad"] == 2
    assert est.on_imu(t + 0.005, [0, 0], [0, 0, 0], 0, 0, 0) is False and c["imu_bad"] == 3
    assert est.on_imu(t + 0.005, [0, 0, 1e300], [0, 0, 0], 0, 0, 0) is False and c["imu_bad"] == 4
    assert est.on_imu(t + 0.005, [0, 0, 9.8], [0, 0, 0], 0, 1.6, 0) is False and c["imu_bad"] == 5
    assert est.on_imu(t + 1e6, [0, 0, 9.8], [0, 0, 0], 0, 0, 0) is False and c["imu_jump"] == 1
    # sonar
    assert est.on_sonar(t, float("nan")) is False and c["sonar_bad"] == 1
    assert est.on_sonar(t, -0.2) is False and c["sonar_bad"] == 2
    assert est.on_sonar(t, "x") is False and c["sonar_bad"] == 3
    # slam/pose
    good = np.diag([1e-3, 1e-3, 1e-4])
    assert est.on_slam_pose(t, float("nan"), 0, 0, good) is False and c["slam_bad"] == 1
    assert est.on_slam_pose(t, 0, 0, 0, -good) is False and c["slam_bad"] == 2  # not positive definite
    assert est.on_slam_pose(t, 0, 0, 0, np.eye(2)) is False and c["slam_bad"] == 3
    assert est.on_slam_pose(t - 5.0, *s0.position[:2], s0.yaw, good) is False and c["slam_too_old"] == 1
    # nothing of it moved the state
    s1 = est.state()
    assert np.all(np.isfinite(s1.position)) and np.all(np.isfinite(s1.covariance))
    assert np.linalg.norm(s1.position - s0.position) < 0.05
    # and it goes on working
    assert est.on_imu(t + 0.005, [0, 0, 9.80665], [0, 0, 0], 0, 0, 0) is True
    assert est.on_uwb(t + 0.005, ANCHOR_IDS, r) is True


def test_imu_gap_is_clamped_and_counted():
    _, est = _started()
    t = est.state().stamp
    assert est.on_imu(t + 2.0, [0, 0, 9.80665], [0, 0, 0], 0, 0, 0) is True
    assert est.counters["imu_gap"] == 1
    assert np.all(np.isfinite(est.state().covariance))


def test_bad_configuration_raises_value_error():
    with pytest.raises(ValueError):
        Estimator(EstimatorParams(uwb_mode="magic"))
    est = Estimator(EstimatorParams())
    for ids, pos in (([1, 2], [[0, 0, 0]]), (["a"], [[0, 0, 0]]), ([1], [[0, 0, float("nan")]]),
                     ([1, 1], [[0, 0, 0], [1, 1, 1]]), ([1], [[0, 0]])):
        with pytest.raises(ValueError):
            est.set_anchors(ids, pos)


def test_latency_compensation_of_slam_pose():
    """A slam/pose stamped 50 ms in the past at ~1 m/s must not pull the estimate back along the path."""
    sc = make_scenario(ScenarioConfig(seed=5, duration=40.0, slam_latency=0.05, slam_sigma_xy=0.01))
    est = Estimator(EstimatorParams())
    res = run(est, sc)
    e = res.pos[:, :2] - res.true_pos[:, :2]
    v = res.true_vel[:, :2]
    speed = np.linalg.norm(v, axis=1)
    m = speed > 0.5
    along = np.sum(e[m] * v[m], axis=1) / speed[m]  # error along the direction of motion
    # uncompensated, the error along track would be about -0.05 s * speed (~ -4 cm); compensated ~ 0
    assert abs(float(np.mean(along))) < 0.01, float(np.mean(along))


def _turn_yaw_rate(t: float) -> float:
    """rad/s: hover, then a turn that speeds up to 65 deg/s in 0.2 s (the flight's turns), holds, and stops."""
    peak, ramp = math.radians(65.0), 0.2
    if t < 1.0:
        return 0.0
    if t < 1.0 + ramp:
        return peak * (t - 1.0) / ramp
    if t < 2.0:
        return peak
    return peak * max(0.0, 1.0 - (t - 2.0) / ramp)


@pytest.mark.parametrize("latency", [0.1, 0.15])
def test_delayed_slam_pose_in_a_turn_is_compared_at_its_stamp(latency):
    """A slam/pose arrives a lockstep_delay late. At the start and the end of a turn the yaw rate changes by
    65 deg/s in 0.2 s, so carrying the state back at the current rate is wrong by up to 1.6 deg at 100 ms
    (ten times the pose's own 0.05 deg): such poses were gated, or pulled yaw off. Carried back by the motion
    the filter integrated since the stamp, every pose is used and yaw stays on the truth."""
    est = Estimator(EstimatorParams())
    est.set_anchors(ANCHOR_IDS, ANCHORS)
    p = np.array([6.0, 4.0, 0.5])
    ranges = np.linalg.norm(ANCHORS - (p + VehicleParams().uwb_mount), axis=1)  # the tag is on the yaw axis
    dt, yaw, t = 0.005, 0.3, 0.0
    pending = []  # slam poses in flight: (due, stamp, yaw)
    cov = np.diag([0.01**2, 0.01**2, math.radians(0.05) ** 2])
    worst = 0.0
    for k in range(int(3.0 / dt)):
        t = k * dt
        if k:
            yaw += _turn_yaw_rate(t) * dt  # as the filter integrates a sample: its rate over the step before it
        est.on_imu(t, [0.0, 0.0, 9.80665], [0.0, 0.0, _turn_yaw_rate(t)], 0.0, 0.0, yaw)
        if k % 20 == 0:
            est.on_uwb(t, ANCHOR_IDS, ranges)
        if k % 5 == 0 and t >= 0.5:
            pending.append((t + latency, t, yaw))
        while pending and pending[0][0] <= t + 1e-9:
            _, stamp, z_yaw = pending.pop(0)
            est.on_slam_pose(stamp, p[0], p[1], z_yaw, cov)
        if est.initialized and t >= 0.5:
            worst = max(worst, abs(wrap_angle(est.state().yaw - yaw)))
    c = est.counters
    assert c["slam_gated"] == 0, c["slam_gated"]
    assert c["slam_used"] >= int((3.0 - 0.5 - latency) * 40) - 1
    assert math.degrees(worst) < 0.1, math.degrees(worst)


def _on_the_ground(est: Estimator, seconds: float, yaw_rate: float = 0.0, bias: float = 0.004,
                   t0: float = 0.0, seed: int = 3) -> float:
    """Feed `seconds` of a vehicle standing on the floor (turned at yaw_rate, rad/s): IMU at 200 Hz with a gyro
    bias (rad/s) and white noise, an AHRS yaw that random-walks 0.1 deg/sqrt(s) (the sensors service's), UWB at
    10 Hz, the sonar reading 'too close' at 20 Hz. Returns the end time."""
    rng = np.random.default_rng(seed)
    p = np.array([6.0, 4.0, 0.1])
    ranges = np.linalg.norm(ANCHORS - (p + VehicleParams().uwb_mount), axis=1)
    dt, yaw, ahrs_err, t = 0.005, 0.3, 0.0, t0
    sigma = est.params.gyro_noise_density / math.sqrt(dt)
    for k in range(int(round(seconds / dt))):
        t = t0 + k * dt
        yaw += yaw_rate * dt
        ahrs_err += math.radians(0.1) * math.sqrt(dt) * rng.standard_normal()
        est.on_imu(t, [0.0, 0.0, 9.80665], [0.0, 0.0, yaw_rate + bias + sigma * rng.standard_normal()],
                   0.0, 0.0, yaw + ahrs_err + math.radians(0.05) * rng.standard_normal())
        if k % 20 == 0:
            est.on_uwb(t, ANCHOR_IDS, ranges)
        if k % 10 == 0:
            est.on_ground(t)
    return t


def test_gyro_bias_is_learnt_on_the_ground_before_take_off():
    """Standing where it was switched on, the sonar reads closer than its minimum: 'yaw rate = 0' then measures
    the gyro bias. In 2 s it is known to ~0.3 mrad/s; without it the filter still has its initial 10 mrad/s,
    the error that turned the map's frame by 0.3 deg before the first scan (docs/estimator.md)."""
    est = Estimator(EstimatorParams())
    est.set_anchors(ANCHOR_IDS, ANCHORS)
    t = _on_the_ground(est, 2.0)
    ibg = STATE_NAMES.index("bgz")
    bg, sd = est.state().gyro_bias, math.sqrt(est.state().covariance[ibg, ibg])
    assert abs(bg - 0.004) < 3 * sd and sd < 5e-4, (bg, sd)
    assert est.counters["zaru_used"] > 350 and est.counters["zaru_gated"] < 10
    # from the drifting AHRS alone the bias is known several times worse
    off = Estimator(EstimatorParams(ground_zaru=False))
    off.set_anchors(ANCHOR_IDS, ANCHORS)
    _on_the_ground(off, 2.0)
    assert off.counters["zaru_used"] == 0
    assert math.sqrt(off.state().covariance[ibg, ibg]) > 3 * sd
    # a measured range: off the ground, no zero-rate update; standing again (too close, at rest, at the rest
    # height) for ground_confirm it is on the ground again and learns on (a table top passing under a vehicle
    # in flight is not: tests/estimator/test_estimator_height.py)
    assert est.on_ground_now
    est.on_sonar(t + 0.005, 0.5)
    assert not est.on_ground_now
    used = est.counters["zaru_used"]
    _on_the_ground(est, 0.5, t0=t + 0.01)
    assert est.on_ground_now and est.counters["ground_readings"] > 40
    assert 0 < est.counters["zaru_used"] - used < 0.5 * 200 - est.params.ground_confirm * 200 + 30


def test_a_vehicle_turned_on_the_ground_is_not_taken_for_a_gyro_bias():
    """Carried and turned at 0.3 rad/s before take-off: the zero-rate samples are gated, not learnt as bias."""
    est = Estimator(EstimatorParams())
    est.set_anchors(ANCHOR_IDS, ANCHORS)
    _on_the_ground(est, 1.0)
    gated = est.counters["zaru_gated"]
    _on_the_ground(est, 1.0, yaw_rate=0.3, t0=1.0)
    assert est.counters["zaru_gated"] - gated > 150
    assert abs(est.state().gyro_bias - 0.004) < 0.002


def test_fuzzed_inputs_never_raise():
    """Random garbage of every kind into every entry point: no exception, and the state stays finite."""
    rng = np.random.default_rng(7)
    _, est = _started()
    t = est.state().stamp
    junk = [None, "x", float("nan"), float("inf"), -1.0, 1e300, [], [1.0], [[1, 2], [3, 4]], np.zeros(5),
            {"a": 1}, object()]

    def pick():
        return junk[rng.integers(len(junk))] if rng.random() < 0.5 else float(rng.normal(0, 5))

    for _ in range(1500):
        t += 0.005
        k = rng.integers(4)
        if k == 0:
            est.on_imu(pick() if rng.random() < 0.2 else t, [pick(), 0, 9.8] if rng.random() < 0.3 else pick(),
                       [0, 0, pick()], pick(), pick(), pick())
        elif k == 1:
            est.on_uwb(pick() if rng.random() < 0.2 else t, [10, pick(), 12], [pick(), pick(), pick()])
        elif k == 2:
            est.on_sonar(pick() if rng.random() < 0.2 else t, pick())
        else:
            est.on_slam_pose(pick(), pick(), pick(), pick(), pick())
    s = est.state()
    assert np.all(np.isfinite(s.position)) and np.all(np.isfinite(s.covariance))
    assert np.all(np.linalg.eigvalsh(s.covariance) > -1e-9)


def test_fuzzed_sonar_messages_never_raise():
    """Garbage in a sonar message's range or limits (on_sonar_reading) or stamp (on_ground): counted, never
    raised, and the state stays finite."""
    rng = np.random.default_rng(11)
    _, est = _started()
    t = est.state().stamp
    junk = [None, "x", float("nan"), float("inf"), -1.0, 1e300, [], [1.0], np.zeros(5), {"a": 1}, object()]

    def pick():
        return junk[rng.integers(len(junk))] if rng.random() < 0.5 else float(rng.normal(1, 2))

    for _ in range(500):
        t += 0.005
        est.on_sonar_reading(pick() if rng.random() < 0.2 else t, pick(), pick(), pick())
        est.on_ground(pick())
    assert est.counters["sonar_bad"] > 0
    s = est.state()
    assert np.all(np.isfinite(s.position)) and np.all(np.isfinite(s.covariance))


def test_imu_time_base_resyncs_after_persistent_rejection():
    """If the clock restarts (or the last stamp was corrupt but plausible), the filter must not refuse
    every IMU sample forever: after imu_resync_after rejections it starts a new time base."""
    _, est = _started()
    n = est.params.imu_resync_after
    t = 0.0
    for _ in range(n - 1):
        t += 0.005
        assert est.on_imu(t, [0, 0, 9.80665], [0, 0, 0], 0, 0, 0) is False
    assert est.counters["imu_resync"] == 0
    t += 0.005
    est.on_imu(t, [0, 0, 9.80665], [0, 0, 0], 0, 0, 0)  # the n-th rejection starts a new time base
    assert est.counters["imu_resync"] == 1 and est.counters["imu_out_of_order"] == n
    assert est.on_imu(t + 0.005, [0, 0, 9.80665], [0, 0, 0], 0, 0, 0) is True
    assert est.state().stamp == pytest.approx(t + 0.005)
