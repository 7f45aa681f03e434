"""The mapper service as a real process, fed by the test acting as sim + sensors + estimator.

The feeder is one lockstep Node named "sensors" that publishes sensor/scan (40 Hz, the sensors' own LIDAR model
ray-cast in maps/map1.toml) and state/pose (200 Hz, the truth plus a slowly wandering error, as an estimator
would give), and reports its progress after every 5 ms step. The stack config maps state/pose to that producer
(`stack.producers`), so the mapper runs under the same lockstep rules as in the stack (a scan stamped t is
handled once every input ≤ t is in, the pose of stamp t before the scan of stamp t) and the run is repeatable;
free-running mode would drop scans the mapper cannot keep up with and make the accuracy depend on timing. One
producer instead of two because the estimator has no main yet and the config refuses a service without one.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import VehicleParams, load_config
from quadscout.common.geometry import rpy_to_quat, wrap_angle
from quadscout.common.mapio import load_map_server
from quadscout.common.node import Node
from quadscout.common.world import load_world
from quadscout.services.mapper.main import lidar_height, slam_covariance
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams
from quadscout.services.mapper.persistence import load_state
from quadscout.services.sensors.lidar import Lidar
from quadscout.services.sensors.params import LidarParams
from quadscout.services.sensors.raycast import Raycaster

from ..conftest import router_at, stack_config, start_service, stop_process

pytestmark = pytest.mark.integration

DT = 0.005  # state/pose at 200 Hz
SCAN_EVERY = 5  # sensor/scan at 40 Hz
RTF = 2.0  # the feeder's pace against the wall clock (the mapper needs ~1 ms per scan)
START = (3.75, 3.0)  # map1, start 0 (bay 1)


def truth(t: float) -> tuple[float, float, float, float, float, float]:
    """A gentle flight through bay 1 of map1: (x, y, z, roll, pitch, yaw), m / rad."""
    x = START[0] + 0.8 * math.sin(0.3 * t)
    y = START[1] + 0.25 * t
    z = 1.0 + 0.1 * math.sin(0.5 * t)
    roll = math.radians(2.0) * math.sin(1.1 * t)
    pitch = math.radians(2.0) * math.sin(0.7 * t)
    yaw = math.pi / 2 + 0.3 * math.sin(0.4 * t)
    return x, y, z, roll, pitch, yaw


def estimate_error(t: float) -> tuple[float, float, float]:
    """The fake estimator's error (x, y, yaw): zero at t = 0, wandering up to ~6 cm / 1.5 deg."""
    return 0.06 * math.sin(0.5 * t), 0.05 * (1.0 - math.cos(0.4 * t)), math.radians(1.5) * math.sin(0.3 * t)


@pytest.fixture
def stack(tmp_path: Path):
    cfg_path, ep = stack_config(tmp_path, (
        "[stack]\nservices = ['sensors', 'mapper']\nmap = 'map1'\nseed = 5\nlockstep = true\n"
        "producers = { 'state/pose' = 'sensors', 'state/uwb_fix' = 'sensors' }\n"
        f"[mapper]\nsnapshot_dir = '{tmp_path / 'snap'}'\nsnapshot_period = 2.0\nmap_start_wait = 0.0\n"
        "correction_delay = 1.0\n"))
    cfg = load_config(cfg_path)
    procs: list[subprocess.Popen] = []

    def start_mapper() -> subprocess.Popen:
        procs.append(start_service("mapper", cfg_path, tmp_path / f"mapper{len(procs)}.log"))
        return procs[-1]

    with router_at(ep):
        yield cfg, start_mapper, tmp_path
        for p in procs:
            stop_process(p)


class Listener:
    """Plain Zenoh subscribers (no lockstep) for slam/pose, map/grid and the mapper's heartbeat."""

    def __init__(self, cfg) -> None:
        self.keys = K.Keys(cfg.stack.vehicle)
        self.session = zenoh.open(zenoh_config(cfg.zenoh, mode="client"))
        self.poses: list[M.SlamPose] = []
        self.grids: list[M.OccupancyGrid] = []
        self.beats: list[M.Heartbeat] = []
        self.lock = threading.Lock()
        self.subs = [
            self.session.declare_subscriber(self.keys.data(K.SLAM_POSE), self._cb(self.poses, M.SlamPose)),
            self.session.declare_subscriber(self.keys.data(K.MAP_GRID), self._cb(self.grids, M.OccupancyGrid)),
            self.session.declare_subscriber(self.keys.heartbeat("mapper"), self._cb(self.beats, M.Heartbeat)),
        ]

    def _cb(self, out: list, cls: type):
        def on_sample(s: zenoh.Sample) -> None:
            msg = M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding), cls)
            with self.lock:
                out.append(msg)
        return on_sample

    def beat_after(self, stamp: float, timeout: float = 10.0) -> M.Heartbeat:
        """The first heartbeat whose last handled stamp is ≥ `stamp`."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                for hb in self.beats:
                    if hb.last_stamp >= stamp - 1e-9:
                        return hb
            time.sleep(0.1)
        raise AssertionError(f"no mapper heartbeat past t={stamp} within {timeout} s")

    def wait_poses(self, stamp: float, timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if self.poses and self.poses[-1].header.stamp >= stamp - 1e-9:
                    return
            time.sleep(0.05)
        raise AssertionError(f"no slam/pose at t={stamp} within {timeout} s")

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


class Feeder:
    """sim + sensors + estimator: truth → LIDAR scans (sensors' model) and noisy state/pose, in lockstep."""

    def __init__(self, cfg, pose_from: int = 0) -> None:
        self.node = Node("sensors", cfg)
        self.lidar = Lidar(Raycaster(load_world("map1")), LidarParams())
        self.rng = np.random.default_rng(11)
        self.k = 0
        self.pose_from = pose_from  # first step with a state/pose (before it, scans have no prior)
        self.scan_stamps: list[float] = []
        self.node.start()

    def bad_scans(self, t: float) -> list[M.LaserScan]:
        """One of each kind of bad scan, stamped between t and the next step."""
        good = self.scan(t)
        n = len(good.ranges)
        out = []
        short = self.scan(t)
        short.ranges = short.ranges[:1000]
        out.append(short)
        neg = self.scan(t)
        neg.ranges = neg.ranges.copy()
        neg.ranges[100] = -1.0
        out.append(neg)
        wide = self.scan(t)
        wide.angle_increment = 0.01  # 1080 * 0.01 rad = 10.8 rad: more than one turn
        out.append(wide)
        nan = self.scan(t)
        nan.ranges = nan.ranges.copy()
        nan.ranges[5] = np.nan  # the codec refuses it on the mapper's side: a decode error, not a handler call
        out.append(nan)
        for i, m in enumerate(out):
            m.header = M.Header(round(t + 0.0005 * (i + 1), 9), 0, "laser")
        assert all(len(m.ranges) == n for m in out if m is not short)
        return out

    def scan(self, t: float) -> M.LaserScan:
        x, y, z, roll, pitch, yaw = truth(t)
        sc = self.lidar.scan(np.array([x, y, z]), rpy_to_quat(roll, pitch, yaw), self.rng)
        return M.LaserScan(M.Header(t, 0, "laser"), float(sc.angle_min), float(sc.angle_increment),
                           float(sc.range_min), float(sc.range_max), np.asarray(sc.ranges, np.float32))

    def pose(self, t: float) -> M.PoseEstimate:
        x, y, z, roll, pitch, yaw = truth(t)
        ex, ey, eyaw = estimate_error(t)
        return M.PoseEstimate(M.Header(t, 0, "world"), np.array([x + ex, y + ey, z]), np.zeros(3), roll, pitch,
                              float(wrap_angle(yaw + eyaw)), np.zeros((0, 0)), [])

    def run_until(self, until: float, bad_at: float | None = None, deadline: float = 120.0) -> None:
        node = self.node
        wall0, t0 = time.monotonic(), self.k * DT
        end = wall0 + deadline
        while self.k * DT < until - 1e-9:
            assert time.monotonic() < end, f"feeder stuck at t={self.k * DT}"
            t = round(self.k * DT, 9)
            ahead = wall0 + (t - t0) / RTF - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            node.now = t
            if self.k >= self.pose_from:
                node.publish(K.STATE_POSE, self.pose(t))
            if self.k % SCAN_EVERY == 0:
                node.publish(K.SENSOR_SCAN, self.scan(t))
                self.scan_stamps.append(t)
            self.extra(t)
            node.report_progress(t)
            if bad_at is not None and abs(t - bad_at) < 1e-9:
                for m in self.bad_scans(t):
                    node.publish(K.SENSOR_SCAN, m)
            node.pump()
            self.k += 1
        node.report_progress(round(self.k * DT, 9))

    def extra(self, t: float) -> None:
        """More messages of step t (a subclass's)."""

    def close(self) -> None:
        self.node.close()


START_ERROR = (0.22, -0.15)  # the estimator's position error at the first scan (m): the map's offset without UWB


class UwbFeeder(Feeder):
    """An estimator 0.26 m off at the start that converges over a few seconds (as the real one does), and UWB
    fixes at 10 Hz (truth + 0.1 m noise, a fifth of them 0.4 m off with a larger range residual: a blocked
    anchor)."""

    def pose(self, t: float) -> M.PoseEstimate:
        msg = super().pose(t)
        decay = math.exp(-t / 2.0)
        msg.position = msg.position + np.array([START_ERROR[0] * decay, START_ERROR[1] * decay, 0.0])
        return msg

    def extra(self, t: float) -> None:
        if self.k % 20:
            return
        x, y, z, *_ = truth(t)
        blocked = self.rng.random() < 0.2
        e = self.rng.normal(0.0, 0.1, 2) + (np.array([0.4, 0.0]) if blocked else 0.0)
        # a blocked anchor's long range leaves a larger range residual in the fix
        self.node.publish(K.STATE_UWB_FIX, M.UwbFix(M.Header(t, 0, "world"), np.array([x + e[0], y + e[1], z]),
                                                    np.diag([0.01, 0.01, 0.01]), 6, 0.3 if blocked else 0.05))


def pose_errors(poses: list[M.SlamPose]) -> tuple[np.ndarray, np.ndarray]:
    exy, eyaw = [], []
    for p in poses:
        x, y, _, _, _, yaw = truth(p.header.stamp)
        exy.append(math.hypot(p.x - x, p.y - y))
        eyaw.append(abs(wrap_angle(p.yaw - yaw)))
    return np.array(exy), np.degrees(np.array(eyaw))


def rmse(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def occupied_near_walls(grid: M.OccupancyGrid, tol_cells: int = 1) -> float:
    """Fraction of the grid's occupied cells within tol cells of a ground-truth occupied cell of map1."""
    spec, truth_occ = load_world("map1").occupancy(grid.resolution)
    occ = np.argwhere(grid.data >= 65)
    assert occ.size, "the map has no occupied cell"
    wx = grid.origin_x + (occ[:, 1] + 0.5) * grid.resolution
    wy = grid.origin_y + (occ[:, 0] + 0.5) * grid.resolution
    ix = np.floor((wx - spec.origin_x) / spec.resolution).astype(int)
    iy = np.floor((wy - spec.origin_y) / spec.resolution).astype(int)
    t = np.asarray(truth_occ) > 0
    hit = np.zeros(len(ix), bool)
    for dy in range(-tol_cells, tol_cells + 1):
        for dx in range(-tol_cells, tol_cells + 1):
            jx, jy = np.clip(ix + dx, 0, t.shape[1] - 1), np.clip(iy + dy, 0, t.shape[0] - 1)
            hit |= t[jy, jx]
    return float(hit.mean())


def known_fraction(ref: M.OccupancyGrid, other: M.OccupancyGrid) -> float:
    """Fraction of the cells known (≥ 0) in `ref` that are known in `other` too (same resolution)."""
    iy, ix = np.nonzero(ref.data >= 0)
    ox = ix + int(round((ref.origin_x - other.origin_x) / ref.resolution))
    oy = iy + int(round((ref.origin_y - other.origin_y) / ref.resolution))
    h, w = other.data.shape
    inside = (ox >= 0) & (ox < w) & (oy >= 0) & (oy < h)
    known = np.zeros(len(ix), bool)
    known[inside] = other.data[oy[inside], ox[inside]] >= 0
    return float(known.mean())


def get_latched_grid(cfg, timeout: float = 5.0) -> M.OccupancyGrid | None:
    """A late joiner: a fresh session asks for map/grid once."""
    keys = K.Keys(cfg.stack.vehicle)
    with zenoh.open(zenoh_config(cfg.zenoh, mode="client")) as s:
        for reply in s.get(keys.data(K.MAP_GRID), timeout=timeout):
            if reply.ok is not None:
                return M.decode(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), str(reply.ok.encoding),
                                M.OccupancyGrid)
    return None


def fly_mapper(stack, feeder_type, until: float, *, latched_grid: bool = True, **run_args):
    """Start the mapper of `stack` and feed it with a feeder_type(cfg) until sim time `until` (s; run_args go
    to its run_until), waiting for the slam/pose and the heartbeat of the last scan and asserting the mapper
    lives. Returns (listener, feeder, that heartbeat, the grid a late joiner gets or None): the listener is
    still open."""
    cfg, start_mapper, _ = stack
    listener = Listener(cfg)
    feeder = feeder_type(cfg)
    proc = start_mapper()
    grid = None
    try:
        assert feeder.node.wait_alive(["mapper"], 60.0) == [], "mapper did not come up"
        feeder.run_until(until, **run_args)
        listener.wait_poses(feeder.scan_stamps[-1])
        hb = listener.beat_after(feeder.scan_stamps[-1])
        if latched_grid:
            grid = get_latched_grid(cfg)
    finally:
        feeder.close()
    assert proc.poll() is None, "mapper died"
    return listener, feeder, hb, grid


def test_pure_helpers() -> None:
    p = MapperParams()
    cov = slam_covariance(np.diag([1e-6, 4e-6, 1e-8]), p)
    assert cov[0, 0] == pytest.approx(1e-6 + 0.02 ** 2)
    assert cov[2, 2] == pytest.approx(1e-8 + math.radians(0.5) ** 2)
    assert (np.linalg.eigvalsh(cov) > 0).all()
    assert lidar_height(1.0, 0.0, 0.0, -0.097) == pytest.approx(0.903)
    assert lidar_height(1.0, 0.3, 0.0, -0.1) == pytest.approx(1.0 - 0.1 * math.cos(0.3))
    # the mapper's LIDAR mount is the sensors' (the floor filter depends on it): both read [vehicle]
    assert Mapper(p).lidar_z == pytest.approx(VehicleParams().lidar_mount[2]) == pytest.approx(-0.097)


def test_no_map_is_started_from_a_scan_without_usable_beams() -> None:
    """On the ground every beam is a floor hit: the map must wait for the first scan with end points."""
    m = Mapper(MapperParams(), 1081)
    a = np.radians(np.linspace(-135.0, 135.0, 1081))
    r = np.full(1081, 3.0)
    pose, c = m.process_scan(r, a, (1.0, 2.0, 0.3), roll=0.0, pitch=0.0, height=0.05)  # floor-level LIDAR
    assert m.grid is None and c[0, 0] >= 1.0 and pose == pytest.approx([1.0, 2.0, 0.3])
    m.process_scan(r, a, (1.0, 2.0, 0.3), roll=0.0, pitch=0.0, height=0.9)
    assert m.grid is not None and m.n_updates == 1


def test_service_tracks_the_path_and_serves_the_map(stack) -> None:
    listener, feeder, hb, grid = fly_mapper(stack, Feeder, 8.0)
    with listener.lock:
        poses, grids = list(listener.poses), list(listener.grids)
    listener.close()

    # one slam/pose per scan, stamped with the scan's stamp
    assert [p.header.stamp for p in poses] == pytest.approx(feeder.scan_stamps)
    exy, eyaw = pose_errors(poses)
    prior_xy = np.array([math.hypot(*estimate_error(t)[:2]) for t in feeder.scan_stamps])
    print(f"slam/pose RMSE {rmse(exy):.4f} m {rmse(eyaw):.3f} deg; prior RMSE {rmse(prior_xy):.4f} m; "
          f"median {hb.counters['scan_ms_median']} ms/scan, max {hb.counters['scan_ms_max']} ms")
    assert rmse(exy) <= 0.03 and rmse(eyaw) <= 0.5
    assert rmse(exy) < 0.5 * rmse(prior_xy)  # the matcher, not the prior, gives the pose
    for p in poses:
        assert p.covariance[0, 0] >= 0.02 ** 2 and p.covariance[2, 2] >= math.radians(0.5) ** 2
        assert (np.linalg.eigvalsh(p.covariance) > 0).all()
    assert np.mean([p.score for p in poses[1:]]) > 0.5

    # map/grid every 0.5 s of sim time, latched: a late joiner gets the latest at once
    stamps = [g.header.stamp for g in grids]
    assert len(stamps) >= 14 and all(abs(s / 0.5 - round(s / 0.5)) < 1e-6 for s in stamps)
    assert grid is not None, "a late joiner got no map"
    assert grid.header.stamp == pytest.approx(stamps[-1])
    assert (grid.data >= 0).sum() > 5000  # free and occupied cells of bay 1
    assert occupied_near_walls(grid) >= 0.95

    c = hb.counters
    assert c["matched"] == len(feeder.scan_stamps) and c["dropped_bad"] == 0 and c.get("handler_errors", 0) == 0
    assert c["map_updates"] >= 2 and c["resumed"] == 0
    assert 0 < c["scan_ms_median"] < 50.0


def test_the_map_is_in_the_uwb_frame_not_the_first_scans(stack) -> None:
    """The map starts where the estimator was at the first scan, 0.27 m off; the UWB fixes move it (one
    correction, counted in slam/pose.correction) into the anchors' frame while the flight goes on."""
    listener, feeder, hb, grid = fly_mapper(stack, UwbFeeder, 18.0)
    with listener.lock:
        poses = list(listener.poses)
    listener.close()
    c = hb.counters
    exy, _ = pose_errors(poses)
    late = np.array([p.header.stamp for p in poses]) > 14.0
    ts = np.array([p.header.stamp for p in poses])
    print("error by second:", [round(float(exy[(ts >= t) & (ts < t + 1)].mean()), 3) for t in range(0, 18, 2)],
          [p.correction for p in poses[::40]])
    print(f"slam/pose error first {exy[0]:.3f} m, after 14 s RMSE {rmse(exy[late]):.4f} m; offset "
          f"({c['map_offset_x']}, {c['map_offset_y']}), corrections {c['corrections']}, uwb fixes "
          f"{c['uwb_fixes']}")
    assert exy[0] > 0.2  # the map did start off
    assert rmse(exy[late]) <= 0.05
    assert math.hypot(c["map_offset_x"] + START_ERROR[0], c["map_offset_y"] + START_ERROR[1]) <= 0.05
    assert c["corrections"] >= 1 and c["uwb_fixes"] >= 100 and c["graph_errors"] == 0
    assert poses[-1].correction == c["corrections"] and poses[0].correction == 0
    assert occupied_near_walls(grid) >= 0.95


def test_bad_scans_are_counted_and_survived(stack) -> None:
    cfg = stack[0]
    listener, feeder, hb, _ = fly_mapper(  # the scan of t = 0 comes before any state/pose
        stack, lambda cfg: Feeder(cfg, pose_from=1), 3.0, latched_grid=False, bad_at=1.0)
    with listener.lock:
        poses = list(listener.poses)
    listener.close()
    c = hb.counters
    assert c["dropped_no_pose"] == 1
    assert c["bad_length"] == 1 and c["bad_values"] == 1 and c["bad_angles"] == 1 and c["dropped_bad"] == 3
    assert hb.decode_errors.get(K.Keys(cfg.stack.vehicle).data(K.SENSOR_SCAN)) == 1  # the NaN scan
    assert c.get("handler_errors", 0) == 0
    # every good scan after the first pose was matched, bad ones produced no pose
    assert [p.header.stamp for p in poses] == pytest.approx(feeder.scan_stamps[1:])
    exy, eyaw = pose_errors(poses)
    assert rmse(exy) <= 0.03 and rmse(eyaw) <= 0.5


def snapshot_stamp(path: Path) -> float:
    try:
        return load_state(str(path)).last_stamp
    except (OSError, ValueError, KeyError, EOFError):
        return -1.0


@pytest.mark.slow
def test_kill_restart_resumes_from_the_snapshot_and_a_new_run_starts_afresh(stack) -> None:
    cfg, start_mapper, tmp = stack
    snap = tmp / "snap" / "mapper.npz"
    listener = Listener(cfg)
    feeder = Feeder(cfg)
    proc = start_mapper()
    try:
        assert feeder.node.wait_alive(["mapper"], 60.0) == []
        feeder.run_until(5.0)
        listener.wait_poses(feeder.scan_stamps[-1])
        # snapshots every 2 s of sim time: the one of t = 4 is on disk
        end = time.monotonic() + 10.0
        while snapshot_stamp(snap) < 3.9 and time.monotonic() < end:
            time.sleep(0.1)
        saved_at = snapshot_stamp(snap)
        assert saved_at >= 3.9
        assert (tmp / "snap" / "map.pgm").exists()
        spec, pgm = load_map_server(str(tmp / "snap" / "map.yaml"))
        assert (pgm == 100).sum() > 100
        with listener.lock:
            before = [g for g in listener.grids if g.header.stamp <= saved_at + 1e-9][-1]
        proc.send_signal(signal.SIGKILL)  # mid-run: no shutdown snapshot
        proc.wait(10.0)
        end = time.monotonic() + 10.0
        while "mapper" in feeder.node.alive() and time.monotonic() < end:
            feeder.node.pump()
            time.sleep(0.05)
        n_before = len(listener.poses)
        proc = start_mapper()
        assert feeder.node.wait_alive(["mapper"], 60.0) == []
        t_restart = feeder.k * DT
        feeder.run_until(8.0)
        listener.wait_poses(feeder.scan_stamps[-1])
        hb = listener.beat_after(feeder.scan_stamps[-1])
    finally:
        feeder.close()
    assert proc.poll() is None
    with listener.lock:
        after_poses = [p for p in listener.poses[n_before:]]
        after_grids = [g for g in listener.grids if g.header.stamp > t_restart]
    assert hb.counters["resumed"] == 1 and hb.counters.get("handler_errors", 0) == 0
    # the map right after the restart holds at least what the snapshot had (not a one-scan map)
    first = after_grids[0]
    # (a fresh map from the first scan after the restart would know only ~86 % of the cells `before` knew)
    assert known_fraction(before, first) >= 0.97
    assert occupied_near_walls(first) >= 0.95
    # and the pose goes on from where it was, matched against the restored map
    assert after_poses and after_poses[0].header.stamp >= t_restart - 1e-9
    exy, eyaw = pose_errors(after_poses)
    print(f"after restart: slam/pose RMSE {rmse(exy):.4f} m {rmse(eyaw):.3f} deg over {len(after_poses)} scans")
    assert rmse(exy) <= 0.03 and rmse(eyaw) <= 0.5

    # a new run (sim time starts again at 0, older than the snapshot): the mapper starts afresh
    proc.send_signal(signal.SIGINT)
    proc.wait(20.0)
    assert snapshot_stamp(snap) >= feeder.scan_stamps[-1] - 1e-6  # the shutdown snapshot
    listener.beats.clear()
    feeder2 = Feeder(cfg)
    proc = start_mapper()
    try:
        assert feeder2.node.wait_alive(["mapper"], 60.0) == []
        feeder2.run_until(1.0)
        hb2 = listener.beat_after(feeder2.scan_stamps[-1])
    finally:
        feeder2.close()
    listener.close()
    assert hb2.counters["resumed"] == 0 and hb2.counters["matched"] == len(feeder2.scan_stamps)
    assert os.path.exists(tmp / "mapper1.log")
