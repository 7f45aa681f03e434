"""A prior the mapper does not have to trust: the odometry checks (prior.py), the correlative search (csm.py),
scans that fit nowhere kept out of the map, and the pose graph's loop closure (posegraph.py, backend.py), on
the synthetic room."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadscout.common.geometry import compose_se2, relative_se2, wrap_angle
from quadscout.services.mapper import csm
from quadscout.services.mapper.anchor import fit_offset
from quadscout.services.mapper.backend import GraphBackend
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams
from quadscout.services.mapper.prior import FIRST, JUMP, NOISY, OK, STALL, OdometryPrior

from .conftest import raycast


# ------------------------------------------------------------------------------------------ OdometryPrior
def _feed(odo: OdometryPrior, odom, stamp, matched, predicted=None):
    prior, verdict = odo.prior(odom, stamp, predicted)
    odo.matched(matched, stamp)
    return prior, verdict


def test_prior_follows_clean_odometry():
    odo = OdometryPrior(3.0, math.pi)
    assert _feed(odo, [0, 0, 0], 0.0, [1.0, 2.0, 0.5])[1] == FIRST
    prior, v = odo.prior([0.1, 0.0, 0.0], 0.1)
    assert v == OK
    assert prior == pytest.approx(compose_se2(np.array([1.0, 2.0, 0.5]), np.array([0.1, 0.0, 0.0])))


def test_stall_then_catch_up_is_composed_from_the_last_fresh_reading():
    """The same reading for 3 scans while the scans show motion, then the reading it should have had: the
    prior of the catch-up is the pose at the last fresh reading ⊕ the whole odometry step, not that step
    added to the poses matched during the stall."""
    odo = OdometryPrior(3.0, math.pi)
    _feed(odo, [0, 0, 0], 0.0, [0, 0, 0])
    _feed(odo, [0.1, 0, 0], 0.1, [0.1, 0, 0])
    for k, x in enumerate((0.2, 0.3, 0.4)):  # stalled at 0.1 while the robot goes on
        prior, v = odo.prior([0.1, 0, 0], 0.2 + 0.1 * k)
        assert v == STALL
        if k == 0:
            assert prior == pytest.approx([0.1, 0, 0])  # not moved yet since the reading: standing
        else:
            assert prior is None  # the scans say it moves: the odometry is stale, predict instead
        odo.matched([x, 0, 0], 0.2 + 0.1 * k)
    prior, v = odo.prior([0.5, 0, 0], 0.5)
    assert v == OK and prior == pytest.approx([0.5, 0, 0])


def test_a_standing_robot_keeps_its_pose_in_a_stall():
    odo = OdometryPrior(3.0, math.pi)
    _feed(odo, [1, 1, 0], 0.0, [0, 0, 0])
    for k in range(5):
        prior, v = _feed(odo, [1, 1, 0], 0.1 * (k + 1), [0.001, 0, 0])
        assert v == STALL and prior is not None and abs(prior[0]) < 0.01


@pytest.mark.parametrize("step", [(1.5, 0.0, 0.0), (0.0, 0.0, math.pi / 2)])
def test_a_step_no_vehicle_makes_in_one_scan_is_a_jump(step):
    odo = OdometryPrior(3.0, math.pi)
    _feed(odo, [0, 0, 0], 0.0, [0, 0, 0])
    for k in range(1, 6):  # a 0.1 s scan period
        _feed(odo, [0.02 * k, 0, 0], 0.1 * k, [0.02 * k, 0, 0])
    prior, v = odo.prior(compose_se2(np.array([0.1, 0, 0]), np.array(step)), 0.6)
    assert v == JUMP and prior is None
    odo.matched([0.12, 0, 0], 0.6)
    # after the jump the odometry is good relative to itself again
    prior, v = odo.prior(compose_se2(compose_se2(np.array([0.1, 0, 0]), np.array(step)), np.array([0.02, 0, 0])),
                         0.7)
    assert v == OK and prior == pytest.approx([0.14, 0, 0], abs=1e-9)


def test_odometry_worse_than_the_motion_model_is_not_used():
    rng = np.random.default_rng(0)
    odo = OdometryPrior(30.0, 30.0)
    o = np.zeros(3)
    verdicts = []
    for k in range(60):
        truth = np.array([0.05 * k, 0.0, 0.0])
        o = o + np.array([0.05, 0, 0]) + rng.normal(0, [0.1, 0.1, 0.1])  # ten times a wheel odometry's noise
        _, v = _feed(odo, o, 0.1 * k, truth, predicted=truth + np.array([0.002, 0, 0]))
        verdicts.append(v)
    assert verdicts[-20:].count(NOISY) == 20


# ------------------------------------------------------------------------------------------ csm + mapper
def _room_mapper(angles, params: MapperParams | None = None) -> tuple[Mapper, np.ndarray]:
    m = Mapper(params or MapperParams(loop_closure=False), expected_beams=angles.size)
    start = np.array([2.0, 1.5, 0.3])
    for k in range(3):  # a few scans from nearby poses, so the map is not one scan's
        p = start + np.array([0.05 * k, 0.0, 0.01 * k])
        m.process_scan(raycast(p, angles), angles, p, height=1.0)
    return m, start


def test_correlative_search_finds_a_pose_far_outside_the_gauss_newton_basin(hokuyo_angles):
    m, start = _room_mapper(hokuyo_angles)
    true = start + np.array([0.7, 0.6, math.radians(50)])
    r = raycast(true, hokuyo_angles)
    keep = np.isfinite(r)
    sx = np.ascontiguousarray(r[keep] * np.cos(hokuyo_angles[keep]))
    sy = np.ascontiguousarray(r[keep] * np.sin(hokuyo_angles[keep]))
    g, lv = m.grid, m.grid.levels[-1]
    cands = csm.search(lv.prob, g.origin_x, g.origin_y, lv.resolution, sx, sy, start, 1.0, math.pi / 2)
    best = cands[0]
    assert math.hypot(*(best[:2] - true[:2])) <= 1.5 * lv.resolution
    assert abs(wrap_angle(best[2] - true[2])) <= math.radians(3)


def test_an_untrusted_prior_far_off_is_recovered(hokuyo_angles):
    """A jump of the prior (0.8 m, 60 deg) the checks flagged (trusted=False): Gauss-Newton from it fits
    poorly, the wide search finds the pose."""
    m, start = _room_mapper(hokuyo_angles)
    true = start + np.array([0.1, 0.05, 0.02])
    wrong = compose_se2(true, np.array([0.6, -0.5, math.radians(60)]))
    pose, _ = m.process_scan(raycast(true, hokuyo_angles), hokuyo_angles, wrong, height=1.0, trusted=False)
    assert m.last_searched and m.n_rejected == 0
    assert math.hypot(*(pose[:2] - true[:2])) < 0.03 and abs(wrap_angle(pose[2] - true[2])) < math.radians(1)


def test_a_scan_that_fits_nowhere_is_not_written_into_the_map(hokuyo_angles):
    m, start = _room_mapper(hokuyo_angles)
    before = m.grid.levels[0].log_odds.copy()
    n_updates = m.n_updates
    # a scan of another place: a long corridor 1.2 m wide, far bigger than the room, from the room's pose
    corridor = [((-50.0, 0.9), (50.0, 0.9)), ((-50.0, 2.1), (50.0, 2.1))]
    r = raycast(np.array([2.3, 1.5, 1.2]), hokuyo_angles, corridor)
    pose, cov = m.process_scan(r, hokuyo_angles, start + np.array([0.6, 0.0, 0.2]), height=1.0)
    assert m.n_rejected == 1 and m.n_updates == n_updates
    assert np.array_equal(m.grid.levels[0].log_odds, before)
    assert cov[0, 0] >= 1.0  # the caller can tell


def test_a_good_prior_is_not_searched(hokuyo_angles):
    m, start = _room_mapper(hokuyo_angles)
    true = start + np.array([0.1, 0.0, 0.01])
    m.process_scan(raycast(true, hokuyo_angles), hokuyo_angles, true + np.array([0.03, -0.02, 0.01]), height=1.0)
    assert not m.last_searched and m.n_searched == 0


# ------------------------------------------------------------------------------------------ pose graph
def _tour(angles, params: MapperParams, laps: float = 1.5, n_per_lap: int = 200):
    """Around the room's box (a 19.6 m lap) and on, the prior = truth step with a 0.2 deg/scan heading
    drift: returns the mapper (finished) and the true poses."""
    m = Mapper(params, expected_beams=angles.size)
    corners = np.array([[1.2, 1.2], [6.8, 1.2], [6.8, 5.4], [1.2, 5.4]])
    truths, pose, prev_true = [], None, None
    for s in np.linspace(0, 4 * laps, int(n_per_lap * laps), endpoint=False):
        i, a = int(s) % 4, s - int(s)
        d = corners[(i + 1) % 4] - corners[i]
        true = np.array([*(corners[i] + a * d), math.atan2(d[1], d[0])])
        if prev_true is None:
            prior = true
        else:
            step = relative_se2(prev_true, true)
            step[2] += math.radians(0.2)
            prior = compose_se2(pose, step)
        pose, _ = m.process_scan(raycast(true, angles), angles, prior, height=1.0)
        truths.append(true)
        prev_true = true
    m.finish()
    return m, np.array(truths)


def test_revisiting_closes_verified_loops_and_the_trajectory_stays_right(hokuyo_angles):
    m, truths = _tour(hokuyo_angles, MapperParams())
    b = m.backend
    assert b.n_loops >= 3 and b.errors == 0
    traj = np.array(m.trajectory())
    err = np.hypot(traj[:, 0] - truths[:, 0], traj[:, 1] - truths[:, 1])
    assert err.max() < 0.05, err.max()
    # every loop joins keyframes that are really near each other (none is false)
    est = b.estimates()
    for j, k in b.graph.loops:
        assert math.hypot(*(est[j, :2] - est[k, :2])) <= MapperParams().loop_search_radius + 0.1


def test_graph_backend_offers_a_correction_only_when_the_map_is_off():
    b = GraphBackend(MapperParams())
    sx = np.array([1.0, 2.0, 3.0])
    sy = np.zeros(3)
    b.add_keyframe(0, [0, 0, 0], None, sx, sy, np.zeros(2), 0.0)
    b.add_keyframe(1, [1, 0, 0], [0, 0, 0], sx, sy, np.zeros(2), 1.0)
    assert b.poll() is None  # a chain: the estimates are where the map has the keyframes
    # UWB fixes 0.3 m north of where the map has the body: the map is 0.3 m off the anchors' frame
    for i in range(20):  # over 20 places (one observation per square metre)
        b.add_fix(1, [1.0 * i, 0, 0], [1.0 + 1.0 * i, 0.3], np.eye(2) * 0.1**2)
    b.add_keyframe(2, [2, 0, 0], [1, 0, 0], sx, sy, np.zeros(2), 2.0)
    c = b.poll()
    assert c is not None and c.upto == 2 and c.max_move[0] == pytest.approx(0.3, abs=1e-6)
    assert c.estimates[:, 1] == pytest.approx([0.3, 0.3, 0.3], abs=1e-6)  # moved rigidly, not bent
    assert b.poll() is None


def test_fixes_from_one_place_do_not_move_the_map():
    """A hover's fixes share one place's error: 200 of them are one observation (std 0.1 m), not enough to
    adopt an offset (standard error at most map_start_sigma = 0.05 m)."""
    b = GraphBackend(MapperParams())
    b.add_keyframe(0, [0, 0, 0], None, np.array([1.0]), np.array([0.0]), np.zeros(2), 0.0)
    for i in range(200):
        b.add_fix(0, [0, 0, 0], [0.001 * (i % 7), 0.3], np.eye(2) * 0.1**2)
    b.add_keyframe(1, [1, 0, 0], [0, 0, 0], np.array([1.0]), np.array([0.0]), np.zeros(2), 1.0)
    assert b.poll() is None and np.all(b.offset == 0)


def test_offset_fit_shrugs_off_a_biased_stretch():
    """A third of the fixes 0.5 m off (a wall between the tag and an anchor for a while): the robust fit
    stays within a few cm of the true offset, where the mean would move 0.17 m."""
    rng = np.random.default_rng(4)
    n = 300
    pts = rng.uniform(0, 20, (n, 2))
    true = np.array([0.15, -0.2])
    fixes = pts + true + rng.normal(0, 0.1, (n, 2))
    fixes[:100, 0] += 0.5
    t, se = fit_offset(pts, fixes, np.full(n, 0.1))
    assert np.hypot(*(t - true)) < 0.06 and se < 0.01
    assert fit_offset(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))[1] == math.inf


def test_threaded_backend_gives_the_same_estimates():
    p = MapperParams()
    rng = np.random.default_rng(3)
    a, b = GraphBackend(p), GraphBackend(p, threaded=True)
    sx, sy = rng.normal(0, 1, 50), rng.normal(0, 1, 50)
    prev = None
    for k in range(20):
        pose = np.array([0.6 * k, 0.01 * k, 0.02 * k])
        for be in (a, b):
            be.add_keyframe(k, pose, prev, sx, sy, np.zeros(2), float(k))
            be.add_fix(k, [0.0, 0.0, 0.0], pose[:2] + np.array([0.1, 0.0]), np.eye(2) * 0.01)
        prev = pose
    a.finish()
    b.finish(timeout=30.0)
    assert b.errors == 0
    assert np.allclose(a.estimates(), b.estimates(), atol=1e-6)
    assert a.offset == pytest.approx([0.1, 0.0], abs=1e-6)
