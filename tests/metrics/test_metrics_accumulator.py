"""MetricsAccumulator on a whole synthetic run: take-off, flight, maps, collisions, estimates, landing."""

import json
import math

import numpy as np
import pytest
from metrics_synthetic import lawnmower, reveal_map, room_truth

from quadscout.common.grids import GridSpec
from quadscout.services.metrics import MetricsAccumulator, MetricsParams, TruthGrids
from quadscout.services.metrics import entropy as ent
from quadscout.services.metrics import trajectory as trj

RATE = 50.0  # Hz of the synthetic truth


def synthetic_run(acc: MetricsAccumulator, land: bool = True):
    """Rest 2 s at (1, 1), climb 2 s, fly the lawnmower path at 0.5 m/s, descend 2 s, land."""
    path = lawnmower(4000)
    length = trj.path_length(path)
    fly_time = length / 0.5
    dt = 1.0 / RATE
    t = np.arange(0.0, 2 + 2 + fly_time + 2 + dt / 2, dt)
    s = np.clip((t - 4.0) * 0.5, 0.0, length)
    cum = trj.cumulative_distance(path)
    x = np.interp(s, cum, path[:, 0])
    y = np.interp(s, cum, path[:, 1])
    z = 0.05 + np.interp(t, [0, 2, 4, 4 + fly_time, 6 + fly_time], [0, 0, 0.95, 0.95, 0])
    yaw = (0.3 * t + np.pi) % (2 * np.pi) - np.pi  # a steady turn, wrapping through ±π
    known = None
    next_map = 0.0
    for k in range(len(t)):
        acc.on_truth(t[k], (x[k], y[k], z[k]), yaw[k])
        if k % 5 == 0:
            acc.on_estimate(t[k], (x[k] + 0.05, y[k], z[k] - 0.02), yaw[k])
            acc.on_slam_pose(t[k] + 0.01, (x[k], y[k]), yaw[k] + 0.02)  # off-grid stamps: interpolated truth
        if t[k] >= next_map:
            spec, grid = reveal_map(acc.truth, [[x[k], y[k]]], radius=2.5)
            known = grid if known is None else np.where(grid >= 0, grid, known)
            acc.on_map(spec, known, t[k])
            next_map += 2.0
    acc.on_collision(30.0, (5.0, 1.0, 1.0), "wall")
    acc.on_collision(60.0, (9.0, 5.0, 1.0), "wall")
    acc.on_mission_status(t[-1] - 1.0, "returning")
    if land:
        acc.on_mission_status(t[-1], "Landed", "exploration complete", success=True)
    return t, x, y, z, length


@pytest.fixture(scope="module")
def run():
    acc = MetricsAccumulator(room_truth(), MetricsParams())
    t, x, y, z, length = synthetic_run(acc)
    return acc, acc.report(), t, x, y, z, length


def test_thesis_metrics(run):
    acc, rep, t, x, y, z, length = run
    takeoff = t[np.flatnonzero(z > 0.05 + 0.1)[0]]
    assert rep["takeoff_stamp"] == pytest.approx(takeoff)
    assert rep["landing_stamp"] == pytest.approx(t[-1])
    assert rep["t"] == pytest.approx(t[-1] - takeoff)
    assert rep["d"] == pytest.approx(length, rel=1e-3)  # the sampled path cuts the 9 corners by ~2 mm each
    assert rep["P_d"] == pytest.approx(rep["d"] / (9.6 * 7.6))
    tw, xy = acc.mission_trajectory()
    assert rep["H"] == pytest.approx(ent.entropy_metrics(xy, tw, (0, 0, 10, 8), 0.5)["H"])
    k, n = rep["entropy"]["bins_visited"], rep["entropy"]["bins_total"]
    f = k / n
    assert rep["H"] == pytest.approx(-f * math.log2(f) - (1 - f) * math.log2(1 - f))
    assert rep["entropy"]["H_shannon"] > rep["H"]
    assert rep["landed"] and rep["end_reason"] == "exploration complete"
    assert rep["mission_success"] is True and rep["mission_phase"] == "Landed"


def test_coverage_curve(run):
    acc, rep, *_ = run
    c = rep["coverage"]
    assert c["final"] > 0.99
    curve = c["curve"]
    assert len(curve["coverage"]) == rep["samples"]["maps"] > 10
    assert np.all(np.diff(curve["coverage"]) >= -1e-12)  # a perfect mapper never forgets
    times = [c["time_to"][k] for k in ("0.9", "0.95", "0.99")]
    dists = [c["distance_to"][k] for k in ("0.9", "0.95", "0.99")]
    assert all(v is not None for v in times + dists)
    assert times == sorted(times) and dists == sorted(dists)
    # distance at the 90 % map equals 0.5 m/s × (time since the path started), the path starting 4 s in
    i90 = int(np.flatnonzero(np.asarray(curve["coverage"]) >= 0.9)[0])
    stamp = curve["stamp"][i90]
    assert c["time_to"]["0.9"] == pytest.approx(stamp - rep["takeoff_stamp"])
    assert c["distance_to"]["0.9"] == pytest.approx(0.5 * (stamp - 4.0), abs=0.02)


def test_like_with_like_columns(run):
    acc, rep, t, x, y, z, length = run
    c = rep["coverage"]
    assert rep["d95"] == c["distance_to"]["0.95"] and rep["t95"] == c["time_to"]["0.95"]
    # exploring ends with the first "returning" after take-off (1 s before landing)
    end = t[-1] - 1.0
    assert rep["exploration"]["end_stamp"] == pytest.approx(end)
    assert rep["t_explore"] == pytest.approx(end - rep["takeoff_stamp"])
    tw, xy = acc.mission_trajectory()
    assert rep["d_explore"] == pytest.approx(trj.path_length(xy[tw <= end]))
    assert rep["d95"] < rep["d_explore"] <= rep["d"] + 1e-9
    # the tail: the share of t_explore after the coverage came within 1 % of what it reached by then
    ex = rep["exploration"]
    curve = c["curve"]
    stamps, values = np.asarray(curve["stamp"]), np.asarray(curve["coverage"])
    reached = values[stamps <= end].max()
    first = stamps[np.flatnonzero(values >= reached - 0.01)[0]] - rep["takeoff_stamp"]
    assert ex["coverage"] == pytest.approx(reached) and ex["t_saturated"] == pytest.approx(first)
    assert ex["tail_fraction"] == pytest.approx((rep["t_explore"] - first) / rep["t_explore"])
    assert 0.0 <= ex["tail_fraction"] < 1.0


def test_map_quality_collisions_clearance_localisation(run):
    acc, rep, *_ = run
    assert rep["map_iou"]["free"] > 0.95 and rep["map_iou"]["occupied"] > 0.95
    assert rep["collisions"]["count"] == 2
    # the path runs 0.8 m from the walls' inner faces (x = 1 vs face at 0.2); nothing comes closer
    assert rep["min_clearance_m"] == pytest.approx(0.8, abs=0.1 / math.sqrt(2))
    est, slam = rep["localisation"]["estimator"], rep["localisation"]["slam"]
    assert est["position_rmse_m"] == pytest.approx(0.05, abs=1e-6)
    assert est["yaw_max_rad"] == pytest.approx(0.0, abs=1e-6)
    assert est["altitude_rmse_m"] == pytest.approx(0.02, abs=1e-6) and "altitude_rmse_m" not in slam
    # the slam pose is stamped 10 ms late: truth then has turned 0.003 rad more, so the error is 0.02 − 0.003
    assert slam["yaw_rmse_rad"] == pytest.approx(0.017, abs=1e-6)
    assert slam["yaw_max_rad"] == pytest.approx(0.017, abs=1e-6)
    assert slam["position_rmse_m"] < 0.01  # 10 ms later along a 0.5 m/s path: ≤ 5 mm
    assert rep["n_stops"] >= 1  # the climb at the start is a stop


def test_live_values_follow_the_run(run):
    acc, rep, *_ = run
    live = acc.live_values()
    assert live["coverage"] == pytest.approx(rep["coverage"]["final"])
    assert live["distance"] == pytest.approx(rep["d"], abs=1e-9)  # online and offline use the same samples
    assert live["elapsed"] == pytest.approx(rep["t"])
    assert live["collisions"] == 2 and not live["airborne"] and live["phase"] == "Landed"


def test_report_is_strict_json(run):
    _, rep, *_ = run
    text = json.dumps(rep, allow_nan=False)
    assert json.loads(text)["d"] == rep["d"]


def test_a_run_that_never_took_off_or_landed():
    acc = MetricsAccumulator(room_truth())
    for k in range(100):
        acc.on_truth(k * 0.1, (1.0, 1.0, 0.05), 0.0)
    rep = acc.report()
    assert rep["t"] is None and rep["d"] == 0.0 and rep["end_reason"] == "no take-off"
    assert rep["coverage"]["final"] == 0.0 and rep["map_iou"]["free"] is None
    json.dumps(rep, allow_nan=False)

    acc = MetricsAccumulator(room_truth())
    t, *_ = synthetic_run(acc, land=False)
    rep = acc.report(end_reason="timeout")
    assert not rep["landed"] and rep["end_reason"] == "timeout"
    assert rep["t"] == pytest.approx(t[-1] - rep["takeoff_stamp"])


def test_landed_status_before_takeoff_does_not_end_the_mission():
    acc = MetricsAccumulator(room_truth())
    acc.on_truth(0.0, (1.0, 1.0, 0.05), 0.0)
    acc.on_mission_status(0.5, "Landed")  # the mission's initial state
    acc.on_truth(1.0, (1.0, 1.0, 0.5), 0.0)
    acc.on_truth(2.0, (2.0, 1.0, 0.5), 0.0)
    acc.on_mission_status(3.0, "LANDED", "done")
    rep = acc.report()
    assert rep["takeoff_stamp"] == 1.0 and rep["landing_stamp"] == 3.0 and rep["t"] == 2.0
    assert rep["d"] == pytest.approx(1.0)


def test_collision_merge_gap():
    acc = MetricsAccumulator(room_truth(), MetricsParams(collision_merge_gap=1.0))
    for s in (1.0, 1.2, 1.9, 5.0):
        acc.on_collision(s)
    assert acc.collision_count() == 2


class FakeWorld:
    """Duck-typed common.world.World: its reachable grid is on a different (smaller) spec than occupancy."""

    floor_area = 4.0
    bounds = (0.0, 0.0, 2.0, 2.0)

    def occupancy(self, resolution, z=0.5):
        spec = GridSpec(0.0, 0.0, resolution, 20, 20)
        occ = np.zeros((20, 20), bool)
        occ[:, 0] = occ[:, -1] = occ[0, :] = occ[-1, :] = True
        return spec, occ

    def reachable_free(self, start, resolution, clearance=0.0, z=0.5):
        spec = GridSpec(resolution, resolution, resolution, 18, 18)
        return spec, np.ones((18, 18), bool)


def test_truth_from_world_brings_reachable_onto_the_occupancy_grid():
    tg = TruthGrids.from_world(FakeWorld(), (1.0, 1.0), MetricsParams())
    assert tg.reachable.shape == (20, 20)
    assert tg.reachable.sum() == 18 * 18
    assert not (tg.reachable & tg.occupied).any()
    with pytest.raises(ValueError, match="empty"):
        TruthGrids(tg.spec, tg.occupied, np.zeros_like(tg.reachable), 4.0, (0, 0, 2, 2))
