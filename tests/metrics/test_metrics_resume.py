"""A restarted metrics service goes on with its accumulators, and report.json is rewritten as the mission runs,
marked incomplete (issue 18): the service in process, with a stand-in for its node."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from quadscout.common import messages as M
from quadscout.common.config import load_config
from quadscout.services.metrics.main import MetricsService

from ..fakes import FakeNode


def service(tmp_path: Path, restarted: bool = False) -> MetricsService:
    cfg = load_config(None, ["stack.map=map1", f"metrics.out_dir={json.dumps(str(tmp_path / 'run'))}",
                             f"stack.state_dir={json.dumps(str(tmp_path / 'state'))}"], check_services=False)
    return MetricsService(FakeNode(cfg, restarted))


def fly(svc: MetricsService, t0: float, t1: float) -> None:
    """Truth at 20 Hz (take-off at 1 s, then 0.2 m/s north), a tick every second."""
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for t in np.arange(t0, t1, 0.05):
        t = round(float(t), 6)
        svc.node.now = t
        z = 0.05 if t < 1.0 else 0.6
        svc.on_truth(M.Truth(M.Header(t), np.array([3.75, 3.0 + 0.2 * max(t - 1.0, 0.0), z]), q))
        if abs(t - round(t)) < 1e-9:
            svc.on_tick(t)


def land(svc: MetricsService, t0: float, t1: float) -> None:
    """Truth of a vehicle on the floor, disarmed and still, from t0 to t1: the final report waits for rest."""
    q = np.array([0.0, 0.0, 0.0, 1.0])
    x, y = svc.acc._x[-1], svc.acc._y[-1]
    for t in np.arange(t0, t1, 0.05):
        t = round(float(t), 6)
        svc.node.now = t
        svc.on_truth(M.Truth(M.Header(t), np.array([x, y, 0.05]), q))


def test_partial_reports_while_the_mission_runs_and_the_final_one_replaces_them(tmp_path) -> None:
    svc = service(tmp_path)
    fly(svc, 0.0, 25.0)
    report = tmp_path / "run" / "report.json"
    rep = json.loads(report.read_text())
    assert rep["run"]["written_on"] == "partial" and rep["run"]["complete"] is False
    assert rep["run"]["last_truth_stamp"] >= 20.0 and svc.node.counters["partial_reports"] >= 2
    svc.on_mission_status(M.MissionStatus(M.Header(25.0), "Landed", True, True, "explored", 24.0))
    assert json.loads(report.read_text())["run"]["written_on"] == "partial"  # not before the vehicle is at rest
    land(svc, 25.0, 26.0)
    rep = json.loads(report.read_text())
    assert rep["run"]["written_on"] == "mission ended" and rep["run"]["complete"] is True


def test_a_restarted_metrics_service_goes_on_with_its_accumulators(tmp_path) -> None:
    first = service(tmp_path)
    fly(first, 0.0, 20.01)  # snapshots every 5 s of sim time (the last at t = 20); killed then
    assert first.node.counters["snapshots"] >= 4
    d_first = first.acc.live_values()["distance"]
    again = service(tmp_path, restarted=True)
    assert again.node.counters["resumed"] == 1
    assert len(again.acc._t) == len(first.acc._t) and again.acc.takeoff_stamp == first.acc.takeoff_stamp
    assert again.acc.live_values()["distance"] == d_first
    fly(again, 21.0, 30.0)  # it missed 20.05 .. 21.0 (dead, restarting)
    assert again.truth_gaps == [(20.0, 21.0)]
    again.on_mission_status(M.MissionStatus(M.Header(30.0), "Landed", True, True, "explored", 29.0))
    land(again, 30.0, 31.0)
    rep = json.loads((tmp_path / "run" / "report.json").read_text())
    assert rep["run"]["complete"] and rep["run"]["resumed"] and rep["run"]["truth_gaps"] == [[20.0, 21.0]]
    assert abs(rep["d"] - 0.2 * 29.0) < 0.05  # the whole flight, the gap bridged by a straight line
    assert rep["run"]["first_truth_stamp"] == 0.0


def test_a_first_start_discards_a_snapshot_left_in_the_folder(tmp_path) -> None:
    fly(service(tmp_path), 0.0, 5.0)
    fresh = service(tmp_path, restarted=False)
    assert fresh.node.counters["resumed"] == 0 and len(fresh.acc._t) == 0
    assert not fresh.snapshot_path.exists()
    (tmp_path / "state" / "metrics" / "metrics.pkl").write_bytes(b"\x80\x05garbage")
    damaged = service(tmp_path, restarted=True)  # a damaged snapshot: afresh, and no crash
    assert damaged.node.counters["resumed"] == 0 and len(damaged.acc._t) == 0
