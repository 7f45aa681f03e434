"""The metrics service as a real process: the test plays sim, mapper and mission, then reads the run folder."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import load_config
from quadscout.common.geometry import rpy_to_quat
from quadscout.common.grids import occupancy_to_classes
from quadscout.common.mapio import load_map_server
from quadscout.common.node import Node
from quadscout.common.world import load_world

from ..conftest import drive_sim, router_at, stack_config, start_service
from ..fakes import FakeNode

pytestmark = pytest.mark.integration

DT = 0.005
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def stack(tmp_path: Path):
    run_dir = tmp_path / "run"
    cfg_path, ep = stack_config(tmp_path, (
        "[stack]\nservices = ['sim', 'metrics']\nmap = 'map1'\nstart = 0\nseed = 7\nlockstep = true\n"
        "lag = { metrics = 1.0 }\n"
        f"[metrics]\nout_dir = '{run_dir}'\n"))
    cfg = load_config(cfg_path)
    with router_at(ep):
        proc = start_service("metrics", cfg_path, tmp_path / "metrics.log")
        yield cfg, proc, run_dir, tmp_path / "metrics.log"
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)


def flight(t: float, start) -> np.ndarray:
    """On the floor until 0.5 s, climb to 1 m by 1.5 s, fly 1 m north by 2.5 s, hover, land by 4 s."""
    z = float(np.interp(t, [0.0, 0.5, 1.5, 3.0, 4.0], [0.0, 0.0, 1.0, 1.0, 0.0]))
    y = start.y + float(np.interp(t, [1.5, 2.5], [0.0, 1.0]))
    return np.array([start.x, y, z])


def truth_map(world, unknown_from_x: float | None = None) -> M.OccupancyGrid:
    """A 'mapper' grid made from the truth at 0.05 m: 100 in solids, 0 elsewhere, −1 east of unknown_from_x."""
    spec, occ = world.occupancy(0.05, z=0.5)
    data = np.where(occ, 100, 0).astype(np.int8)
    if unknown_from_x is not None:
        xs, _ = spec.cell_to_world(np.arange(spec.width), 0)
        data[:, xs > unknown_from_x] = -1
    return M.OccupancyGrid(M.Header(), spec.resolution, spec.origin_x, spec.origin_y, data)


class Summaries:
    def __init__(self, cfg) -> None:
        self.session = zenoh.open(zenoh_config(cfg.zenoh, mode="client"))
        self.got: list[M.MetricsReport] = []
        self.lock = threading.Lock()
        key = K.Keys(cfg.stack.vehicle).data(K.METRICS_SUMMARY)
        self.sub = self.session.declare_subscriber(key, self._on)

    def _on(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.got.append(M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding), M.MetricsReport))

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def play(cfg, until: float, events: dict, deadline: float = 60.0) -> None:
    """Be the sim (truth at 200 Hz, lockstep with metrics), the mapper and the mission.

    events: stamp → list of (publisher name, topic, message) published right after the truth of that stamp.
    """
    world = load_world("map1")
    start = world.starts[0]
    sim = Node("sim", cfg)
    others = {name: Node(name, cfg) for name in ("mapper", "mission")}
    sim.track("metrics", wait_when_dead=True)
    sim.start()
    try:
        assert sim.wait_alive(["metrics"], 60.0) == []
        assert sim.bus.wait_subscribed([K.SIM_TRUTH], 10.0) == []
        def publish(t: float) -> None:
            sim.now = t
            q = np.asarray(rpy_to_quat(0.0, 0.0, start.yaw), float)
            sim.publish(K.SIM_TRUTH, M.Truth(sim.header(), flight(t, start), q, np.zeros(3), np.zeros(3),
                                             np.zeros(3), 0.5 <= t < 4.0))  # motors on from take-off to landing
            for who, topic, msg in events.get(round(t, 6), []):
                msg.header.stamp = t
                (sim if who == "sim" else others[who]).publish(topic, msg)
            sim.report_progress(t)

        drive_sim(sim, until, DT, publish, deadline)
    finally:
        for n in others.values():
            n.close()
        sim.close()


def wait_for_file(path: Path, timeout: float, log: Path) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        assert time.monotonic() < end, f"no {path} after {timeout} s\n{log.read_text()}"
        time.sleep(0.1)


def test_metrics_writes_a_complete_run_folder_when_the_mission_ends(stack) -> None:
    cfg, proc, run_dir, log = stack
    world = load_world("map1")
    final_map = truth_map(world)
    events = {
        1.0: [("mapper", K.MAP_GRID, truth_map(world, unknown_from_x=6.0))],
        2.0: [("sim", K.SIM_COLLISION, M.Collision(M.Header(), np.array([3.75, 3.5, 1.0]), "wall 3", 0.4, 1))],
        3.0: [("mapper", K.MAP_GRID, final_map),
              ("mission", K.MISSION_STATUS, M.MissionStatus(M.Header(), "return", False, False, "", 2.5))],
        4.5: [("mission", K.MISSION_STATUS, M.MissionStatus(M.Header(), "landed", True, True, "explored", 4.0))],
        5.0: [("mission", K.MISSION_STATUS, M.MissionStatus(M.Header(), "landed", True, True, "again", 4.5))],
    }
    summaries = Summaries(cfg)
    play(cfg, 6.0, events)
    report_path = run_dir / "report.json"
    wait_for_file(report_path, 60.0, log)
    time.sleep(0.5)
    summaries.close()
    rep = json.loads(report_path.read_text())
    first = report_path.read_bytes()

    # the thesis's metrics of the flight: 1 m north while airborne, take-off → landing
    assert rep["d"] == pytest.approx(1.0, abs=0.02)
    assert rep["takeoff_stamp"] == pytest.approx(0.6, abs=0.01)  # 0.1 m above the floor at 0.6 s
    assert rep["landing_stamp"] == pytest.approx(4.5)
    assert rep["t"] == pytest.approx(4.5 - rep["takeoff_stamp"])
    assert rep["H"] is not None and rep["H"] > 0
    assert rep["end_reason"] == "explored" and rep["mission_success"] is True
    assert rep["collisions"]["count"] == 1 and rep["collisions"]["events"][0]["other"] == "wall 3"
    # the final map is the truth itself: it covers the reachable space; the first one did not
    cov = rep["coverage"]
    assert cov["final"] > 0.97 and cov["curve"]["coverage"][0] < cov["final"] - 0.05
    assert rep["map_iou"]["occupied"] > 0.8
    assert rep["samples"]["truth"] >= 900 and rep["samples"]["maps"] == 2

    run = rep["run"]
    assert run["written_on"] == "mission ended" and run["complete"] is True
    assert run["seed"] == 7 and run["map"] == "map1"
    assert set(run["versions"]) >= {"python", "numpy", "pybullet", "eclipse-zenoh"}
    assert run["wall_time_s"] > 0 and run["real_time_factor"] > 0
    assert rep["config"]["stack"]["seed"] == 7 and rep["config"]["metrics"]["out_dir"] == str(run_dir)

    for name in ("trajectory.png", "heatmap.png", "coverage.png"):
        data = (run_dir / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name
    spec, grid = load_map_server(str(run_dir / "map.yaml"))
    assert grid.shape == final_map.data.shape
    assert spec.origin_x == pytest.approx(final_map.origin_x) and spec.resolution == pytest.approx(0.05)
    free, occ, _ = occupancy_to_classes(final_map.data, 65, 20)
    assert np.array_equal(grid == 100, occ) and np.array_equal(grid == 0, free)
    assert set(run["files"]) == {"trajectory.png", "heatmap.png", "coverage.png", "trajectory.csv", "map.pgm",
                                 "map.yaml", "report.json"}
    traj = np.loadtxt(run_dir / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
    assert traj.shape[1] == 3 and np.all(np.diff(traj[:, 0]) > 0)
    assert not [p for p in run_dir.iterdir() if ".tmp" in p.name]

    # live values every second of sim time, the last ones saying the report is out
    stamps = [round(s.header.stamp, 6) for s in summaries.got]
    assert {1.0, 2.0, 3.0, 4.0} <= set(stamps)
    last = max(summaries.got, key=lambda s: s.header.stamp).values
    assert last["report_written"] is True and last["collisions"] == 1 and last["coverage"] > 0.97

    # written once: the second "ended" did not rewrite it; and kill -9 cannot spoil what is on disk
    assert proc.poll() is None
    proc.send_signal(signal.SIGKILL)
    proc.wait(5.0)
    assert report_path.read_bytes() == first
    assert json.loads(report_path.read_text())["end_reason"] == "explored"


def test_metrics_writes_the_report_on_shutdown_when_no_mission_ended(stack) -> None:
    cfg, proc, run_dir, log = stack
    play(cfg, 2.0, {})
    if (run_dir / "report.json").exists():  # nothing ended yet: at most a partial report, said so
        partial = json.loads((run_dir / "report.json").read_text())["run"]
        assert partial["written_on"] == "partial" and partial["complete"] is False
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(60.0) == 0, log.read_text()
    rep = json.loads((run_dir / "report.json").read_text())
    assert rep["run"]["written_on"] == "shutdown"
    assert rep["end_reason"] == "did not land"  # took off at 0.6 s, never landed
    assert rep["coverage"]["final"] == 0.0 and rep["samples"]["maps"] == 0
    # no map: the trajectory is drawn over the ground truth, the map files are absent
    assert (run_dir / "trajectory.png").read_bytes().startswith(PNG_MAGIC)
    assert not (run_dir / "map.pgm").exists()
    assert "map.pgm" not in rep["run"]["files"]


def service(tmp_path: Path, run_dir: Path):
    from quadscout.services.metrics.main import MetricsService

    cfg = load_config(None, ["stack.map=map1", f"metrics.out_dir={json.dumps(str(run_dir))}",
                             f"stack.state_dir={json.dumps(str(tmp_path / 'state'))}"], check_services=False)
    return MetricsService(FakeNode(cfg))


def feed_truth(svc, t0: float, t1: float, z: float = 1.0, vz: float = 0.0, armed: bool = False) -> None:
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for t in np.arange(t0, t1, 0.05):
        svc.node.now = float(t)
        svc.on_truth(M.Truth(M.Header(float(t)), np.array([3.75, 3.0 + 0.1 * t, z]), q,
                             np.array([0.0, 0.0, vz]), armed=armed))


def test_a_fall_after_the_mission_landed_is_in_the_report(tmp_path: Path) -> None:
    """Issue 23: flight reported "touched down" at 1 m and cut its motors; the mission said "landed" with
    success; the impact came after. The report waits for the vehicle to be at rest, counts the floor impact as
    a collision and fails the mission; the touch-down's own slow contact is no collision."""
    run_dir = tmp_path / "run"
    svc = service(tmp_path, run_dir)
    feed_truth(svc, 0.0, 0.5, z=0.1)
    feed_truth(svc, 0.5, 3.0, z=1.0, armed=True)
    svc.on_mission_status(M.MissionStatus(M.Header(3.0), "landed", True, True, "explored", 3.0))
    feed_truth(svc, 3.0, 3.4, z=1.0, vz=-2.0)  # motors cut at 3.0 s, 0.9 m above its resting height: falling
    report = run_dir / "report.json"
    assert not report.exists()
    svc.on_collision(M.Collision(M.Header(3.43), np.array([3.75, 3.3, 0.1]), "floor", 4.2, 1))
    feed_truth(svc, 3.45, 3.9, z=0.1)
    assert not report.exists()  # at rest only since 3.45 s
    feed_truth(svc, 3.9, 4.1, z=0.1)
    rep = json.loads(report.read_text())
    assert rep["collisions"]["count"] == 1 and rep["collisions"]["floor_impacts"] == 1
    assert rep["mission_success"] is False and rep["mission_reported_success"] is True
    assert any("floor impact at 4.20 m/s" in f for f in rep["failures"])
    assert any("motors cut 0.90 m above the floor" in f for f in rep["failures"])
    assert "floor impact" in rep["end_reason"] and rep["landing"]["at_rest"] is True


def test_a_gentle_touch_down_is_no_collision_and_the_mission_stands(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    svc = service(tmp_path, run_dir)
    feed_truth(svc, 0.0, 0.5, z=0.1)
    feed_truth(svc, 0.5, 3.0, z=1.0, armed=True)
    svc.on_collision(M.Collision(M.Header(3.0), np.array([3.75, 3.3, 0.1]), "floor", 0.32, 1))
    feed_truth(svc, 3.0, 3.5, z=0.1, armed=True)  # motors cut on the floor: 0 m above its resting height
    svc.on_mission_status(M.MissionStatus(M.Header(3.5), "landed", True, True, "explored", 3.5))
    feed_truth(svc, 3.5, 4.2, z=0.1)
    rep = json.loads((run_dir / "report.json").read_text())
    assert rep["collisions"]["count"] == 0 and rep["failures"] == [] and rep["mission_success"] is True
    assert rep["landing"]["touchdown_speed_max"] == pytest.approx(0.32)
    assert rep["landing"]["cut_height_max_m"] == pytest.approx(0.0)


def test_the_report_is_written_once_and_a_restarted_service_keeps_it(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    svc = service(tmp_path, run_dir)
    feed_truth(svc, 0.0, 3.0)
    svc.on_tick(1.0)
    topic, summary = svc.node.published[-1]
    assert topic == K.METRICS_SUMMARY and summary.values["report_written"] is False
    svc.on_mission_status(M.MissionStatus(M.Header(3.0), "landed", True, True, "explored", 3.0))
    report = run_dir / "report.json"
    feed_truth(svc, 3.0, 3.1)  # the vehicle is at rest (disarmed, still): the report follows the end
    first = report.read_bytes()
    svc.on_mission_status(M.MissionStatus(M.Header(3.1), "landed", True, False, "other", 3.1))
    svc.on_shutdown()
    assert report.read_bytes() == first and svc.written == "mission ended"

    # a metrics process restarted mid-run (its first truth at 10 s) must not replace the full report
    late = service(tmp_path, run_dir)
    feed_truth(late, 10.0, 12.0)
    late.on_shutdown()
    assert report.read_bytes() == first
    # ... but with no report there it writes what it has, and says it is partial
    report.unlink()
    late2 = service(tmp_path, run_dir)
    feed_truth(late2, 10.0, 12.0)
    late2.on_shutdown()
    rep = json.loads(report.read_text())
    assert rep["run"]["complete"] is False and rep["run"]["first_truth_stamp"] == pytest.approx(10.0)


def test_no_out_dir_writes_nothing(tmp_path: Path, monkeypatch) -> None:
    from quadscout.services.metrics.main import MetricsService

    monkeypatch.chdir(tmp_path)
    svc = MetricsService(FakeNode(load_config(None, ["stack.map=map1"], check_services=False)))
    feed_truth(svc, 0.0, 1.0)
    svc.on_shutdown()
    assert svc.written == "shutdown" and list(tmp_path.iterdir()) == []
