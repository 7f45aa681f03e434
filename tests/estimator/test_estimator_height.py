"""The height above the floor over furniture, on the ground, at take-off and at touch-down (issue 23).

Flights from height_flight.py: the sensors service's sonar model over a world with desks, a level IMU, UWB.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from height_flight import DESK, DESKS, REST, along_the_row, fly, furniture_world, make_flight, smooth_step

from quadscout.services.estimator.ekf import Estimator
from quadscout.services.estimator.params import EstimatorParams


@pytest.mark.parametrize("speed", [1.0, 0.3])
def test_a_row_of_desks_under_the_sonar_leaves_the_altitude_alone(tmp_path, speed):
    """Holding 1.2 m over five 0.75 m desks: the sonar steps 1.15 -> 0.40 m and back ten times. Each step is the
    surface's (the vehicle's own motion explains none of it), so z stays within 5 cm of the truth. At 0.3 m/s
    the cone's rim sweeps each desk's side over several samples: the step is still the desk's."""
    world = furniture_world(tmp_path, DESKS)
    path, duration = along_the_row(speed)
    flight = make_flight(world, path, duration, seed=1)
    # the trace really steps by the desks' height (so a plain sonar update would put z 0.75 m low)
    assert flight.sonar[:, 1].max() - flight.sonar[:, 1].min() > DESK - 0.05
    est = Estimator(EstimatorParams())
    run = fly(est, flight)
    err = run.z_error()
    assert np.max(np.abs(err)) <= 0.05, (np.max(np.abs(err)), run.t[np.argmax(np.abs(err))])
    c = est.counters
    assert c["sonar_steps"] >= 10 and c["sonar_z_resets"] == 0, c
    # over the desks the ground level is the desks', between them and at the end the floor's
    over = np.array([any(abs(p[0] - d[0]) < 0.4 for d in DESKS) for p in run.true_pos])
    assert np.all(np.abs(run.ground_level[over & (run.t > 1.0)] - DESK) < 0.06)
    assert est.ground_offset == 0.0 and c["sonar_floor_returns"] >= 5


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_slow_pass_past_the_desks_keeps_the_altitude_within_limits(tmp_path, seed):
    """At 0.15 m/s (a wall follower's pace along a desk) the cone's 20° rim slides over each desk's side for
    about a second: the range falls in one-inch pieces, each short of an edge. Over the floor the first pieces
    are still fused as motion; once over anything else the sonar moves the ground level alone until the surface
    is flat again (sonar_flat_time), so the pieces cannot bend z and v_z. Measured: max |z error| 0.043, 0.104,
    0.092 m for seeds 1-3 (before: 1.08 m on seed 1, the vehicle believing it had sunk 1 m)."""
    world = furniture_world(tmp_path, DESKS)
    path, duration = along_the_row(0.15)
    est = Estimator(EstimatorParams())
    run = fly(est, make_flight(world, path, duration, seed=seed))
    assert np.max(np.abs(run.z_error())) <= 0.15
    assert np.sqrt(np.mean(run.z_error() ** 2)) <= 0.05
    assert est.ground_offset == 0.0 and est.counters["sonar_floor_returns"] >= 5, est.counters


def test_a_slower_pass_keeps_the_covariance_positive_and_the_altitude_bounded(tmp_path):
    """At 0.08 m/s the ground level restarts from the sonar over a desk. That restart once made P indefinite
    (the restarted state correlated with its partner alone), a later update drove gnd's variance negative and
    the estimator raised on its square root at every later sonar sample (the service counts those as handler
    errors and lives on, with the sonar lost and P indefinite)."""
    world = furniture_world(tmp_path, DESKS)
    path, duration = along_the_row(0.08)
    est = Estimator(EstimatorParams())
    run = fly(est, make_flight(world, path, duration, seed=1))
    assert np.linalg.eigvalsh(est.state().covariance).min() >= -1e-12
    assert np.max(np.abs(run.z_error())) <= 0.15 and est.counters["numerical"] == 0, est.counters


def test_a_real_climb_of_the_same_size_is_followed(tmp_path):
    """The same change of range (0.75 m) made by the vehicle: it climbs from 0.45 to 1.2 m in 2 s over the floor
    while flying at 0.5 m/s. The IMU sees the climb, so nothing of it is a step: z follows it."""
    world = furniture_world(tmp_path, [])

    def path(t):
        x = smooth_step(t, 1.0, 9.0, 1.0, 5.0)
        z = smooth_step(t, 3.0, 5.0, 0.45, 1.2)
        return np.stack([x, np.full_like(t, 4.0), z], axis=-1)

    flight = make_flight(world, path, 8.0, seed=2)
    assert flight.sonar[:, 1].max() - flight.sonar[:, 1].min() > DESK - 0.05
    est = Estimator(EstimatorParams())
    run = fly(est, flight)
    assert np.max(np.abs(run.z_error())) <= 0.05
    assert abs(run.z[-1] - 1.2) < 0.03
    c = est.counters
    assert c["sonar_steps"] == 0 and c["sonar_z_resets"] == 0 and est.ground_offset == 0.0, c
    assert c["sonar_gated"] <= 2, c


def test_an_altitude_estimate_that_is_off_is_corrected_not_taken_for_a_ground_level(tmp_path):
    """The failure of issue 23: the estimate 0.33 m off when the sonar disagrees (there, UWB had pulled it on the
    ground before take-off). Nothing under the vehicle changed: the range's change since the last sample fused
    is what the vehicle's motion explains, so the estimate, not the ground, was wrong. After sonar_reset_after
    samples z restarts from the sonar; the ground level stays the floor's."""
    world = furniture_world(tmp_path, [])

    def path(t):
        return np.stack([smooth_step(t, 1.0, 7.0, 1.0, 4.0), np.full_like(t, 4.0), np.full_like(t, 0.6)], axis=-1)

    flight = make_flight(world, path, 7.0, seed=3)
    est = Estimator(EstimatorParams())
    first = [e for e in flight.events if e[0] <= 2.0]
    rest = [e for e in flight.events if e[0] > 2.0]
    flight.events = first
    fly(est, flight)
    est._ekf.x[2] += 0.33  # the estimate walked off (as UWB pulling it would): the sonar now disagrees
    flight.events = rest
    run = fly(est, flight)
    c = est.counters
    assert c["sonar_z_resets"] >= 1 and c["sonar_steps"] == 0, c
    assert est.ground_offset == pytest.approx(0.0, abs=1e-4)  # the floor (a Kalman update moves it by µm)
    late = run.t > 3.0  # 0.5 s of gated samples, then the reset
    assert np.max(np.abs(run.z_error()[late])) <= 0.05


def _standing(t):
    return np.stack([np.full_like(t, 3.0), np.full_like(t, 4.0), np.full_like(t, REST)], axis=-1)


def test_on_the_ground_the_height_is_the_floor_and_nothing_moves_it(tmp_path):
    """Standing where it was switched on, 4 s, with two anchors' ranges 0.4 m long (a blocked line of sight)
    pulling at it: the altitude is the rest height to 1 cm, the velocity 0, and the estimate does not move by
    centimetres per second."""
    world = furniture_world(tmp_path, [])
    flight = make_flight(world, _standing, 4.0, seed=4, uwb_bias={10: 0.4, 12: 0.4})
    est = Estimator(EstimatorParams())
    run = fly(est, flight)
    assert run.on_ground.all() and est.counters["ground_used"] >= 70
    assert np.max(np.abs(run.z - REST)) <= 0.01
    assert np.max(np.abs(run.vz)) < 0.02
    late = run.t >= 2.0
    xy = run.xy[late]
    assert np.max(np.linalg.norm(xy - xy[0], axis=1)) < 0.02  # < 1 cm/s over the last 2 s


def test_take_off_after_a_short_wait_keeps_height_and_position(tmp_path):
    """The default mission takes off 0.4 s after switch-on: the estimate has had four UWB epochs. It climbs
    straight up to 0.6 m: the altitude follows within 5 cm, and the horizontal estimate, with the vehicle not
    moving sideways, moves no more than its first fix was off (no jump at take-off)."""
    world = furniture_world(tmp_path, [])

    def path(t):
        z = smooth_step(t, 0.4, 2.0, REST, 0.6)
        return np.stack([np.full_like(t, 3.0), np.full_like(t, 4.0), z], axis=-1)

    for seed in range(5):
        flight = make_flight(world, path, 4.0, seed=10 + seed)
        est = Estimator(EstimatorParams())
        run = fly(est, flight)
        assert np.max(np.abs(run.z_error())) <= 0.05, seed
        herr = np.linalg.norm(run.xy - run.true_pos[:, :2], axis=1)
        assert np.max(herr[run.t > 0.4]) <= max(herr[0], 0.05) + 0.05, (seed, herr[0], herr.max())
        assert est.counters["lift_offs"] == 1 and not run.on_ground[-1]


def test_touch_down_whose_impact_the_imu_misses(tmp_path):
    """Descending at 0.3 m/s onto the floor; the few milliseconds of deceleration fall between IMU samples, so
    the IMU goes on saying 'descending, no acceleration' and then 'at rest'. Below the rest height with the sonar
    too close the vehicle stands on the floor: z stays within 2 cm, and the vehicle is on the ground at once."""
    world = furniture_world(tmp_path, [])
    t_contact = 1.5 + (0.6 - REST) / 0.3 - 0.25

    def path(t):
        u = np.clip((t - 1.0) / 0.5, 0.0, 1.0)  # the descent starts smoothly (a quintic to 0.3 m/s in 0.5 s)
        s = 0.5 * (2.5 * u**4 - 3.0 * u**5 + u**6) + np.clip(t - 1.5, 0.0, None)
        z = np.maximum(REST, 0.6 - 0.3 * s)
        return np.stack([np.full_like(t, 3.0), np.full_like(t, 4.0), z], axis=-1)

    flight = make_flight(world, path, t_contact + 2.0, seed=5,
                         accel_override=lambda t: np.where(np.abs(t - t_contact)[:, None] < 0.01, 0.0, np.nan)
                         * np.ones((1, 3)))
    est = Estimator(EstimatorParams())
    run = fly(est, flight)
    assert np.max(np.abs(run.z_error())) <= 0.02
    down = run.t > t_contact + 0.1
    assert run.on_ground[down].all() and np.max(np.abs(run.vz[down])) < 0.05


def test_a_fall_from_one_metre_ends_standing_on_the_floor(tmp_path):
    """Motors cut at 1 m: free fall (the IMU reads 0), the impact at 4.4 m/s clipped away, then at rest. The
    estimate falls with the IMU and is restarted standing on the floor."""
    world = furniture_world(tmp_path, [])
    t_cut = 2.0
    t_hit = t_cut + math.sqrt(2 * (1.0 - REST) / 9.80665)

    def path(t):
        fall = np.clip(t - t_cut, 0.0, t_hit - t_cut)
        z = 1.0 - 0.5 * 9.80665 * fall**2
        return np.stack([np.full_like(t, 3.0), np.full_like(t, 4.0), z], axis=-1)

    def imu(t):  # free fall reads 0 specific force: acceleration -g; the impact is not seen
        out = np.full((len(t), 3), np.nan)
        out[(t > t_cut) & (t < t_hit + 0.01)] = [0.0, 0.0, -9.80665]
        return out

    flight = make_flight(world, path, t_hit + 1.5, seed=6, accel_override=imu)
    est = Estimator(EstimatorParams())
    run = fly(est, flight)
    late = run.t > t_hit + 0.5
    assert run.on_ground[late].all()
    assert np.max(np.abs(run.z_error()[late])) <= 0.02 and np.max(np.abs(run.vz[late])) < 0.05


def test_a_bench_passing_under_the_vehicle_is_not_the_ground(tmp_path):
    """At 0.6 m over a 0.45 m bench the sonar reads too close, as on the ground, and the IMU is quiet; but the
    estimate is far above the rest height: not a landing. Crossing it (1 s and more without a range) the IMU
    and UWB hold z within 5 cm."""
    world = furniture_world(tmp_path, [(5.0, 4.0, 1.0, 2.0, 0.45)])

    def path(t):
        x = smooth_step(t, 1.0, 13.0, 2.0, 8.0)
        return np.stack([x, np.full_like(t, 4.0), np.full_like(t, 0.6)], axis=-1)

    flight = make_flight(world, path, 14.0, seed=7)
    assert (flight.sonar[:, 1] <= 0.16).sum() > 20  # 1 s and more of "too close" over the bench
    est = Estimator(EstimatorParams())
    run = fly(est, flight)
    assert not run.on_ground.any() and est.counters["ground_entered"] == 0
    assert np.max(np.abs(run.z_error())) <= 0.05


def _fly_with_a_wrong_ground_level(est: Estimator, flight, at: float, delta: float):
    """fly(), but at sim time `at` the ground level is put `delta` (m) off: what a half-taken edge leaves (the
    sonar's cone slid over the desk's side in pieces, and one of them was taken for the vehicle's motion)."""
    from quadscout.services.estimator import ekf

    k = next(i for i, e in enumerate(flight.events) if e[0] >= at)
    fly(est, flight, slice(None, k))
    assert est.ground_offset > 0.5, "the fault is meant for a moment over the desk"
    est._ekf.x[ekf.IGND] += delta  # the fault injected (no public way to get a wrong ground level in)
    return fly(est, flight, slice(k, None))


@pytest.mark.parametrize(("at", "delta", "why"), [
    (7.0, 0.15, "mid-desk, measured too high: the sonar then disagrees with z - gnd for as long as it is over it"),
    (7.0, -0.15, "mid-desk, measured too low"),
    (8.0, -0.15, "just before the desk's end, too low: the step down leaves the ground level below the floor"),
])
def test_a_ground_level_measured_wrong_is_corrected_not_taken_out_on_z(tmp_path, at, delta, why):
    """Over a 3 m desk at 1.2 m, the ground level put 0.15 m off: the error stays the ground level's, not z's
    (z within 5 cm of the truth, never restarted from the sonar), and at the desk's end the step down brings the
    ground level back to the floor, from above it or below it."""
    world = furniture_world(tmp_path, [(7.0, 4.0, 3.0, 0.8, DESK)])

    def path(t):
        x = smooth_step(t, 1.0, 13.0, 1.0, 12.0)
        return np.stack([x, np.full_like(t, 4.0), np.full_like(t, 1.2)], axis=-1)

    flight = make_flight(world, path, 14.0, seed=5)
    est = Estimator(EstimatorParams())
    run = _fly_with_a_wrong_ground_level(est, flight, at, delta)
    err = run.z_error()
    assert np.max(np.abs(err)) <= 0.05, (why, np.max(np.abs(err)), run.t[np.argmax(np.abs(err))], est.counters)
    assert est.counters["sonar_z_resets"] == 0, (why, est.counters)
    assert est.ground_offset == 0.0 and abs(run.ground_level[-1]) < 1e-9, why
