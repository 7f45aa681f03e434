"""The mapper service: sensor/scan + state/pose in, slam/pose (every scan) and map/grid (latched) out.

For each scan the prior is the newest state/pose stamped at or before the scan (the estimator comes before the
mapper in stack.services, so in lockstep the pose of the scan's own stamp has been handled first: state/pose is
subscribed first, and at equal stamps the runtime handles subscriptions in that order). Roll and pitch come from
the same state/pose; the LIDAR's height above the floor is its z plus the rotated mount offset. Every scan is
matched (Mapper.process_scan); slam/pose carries the matched pose with the matcher's covariance inflated and
floored (docs/mapper.md, "Service"). map/grid (level 0) goes out every `map_period` of sim time, latched, so a
late joiner gets the newest map at once.

Snapshots (npz + map_server PGM/YAML) are written every `snapshot_period` of sim time and at shutdown, from
copies, on a writer thread: a map2-sized write takes ~75 ms, and in lockstep the whole pipeline would wait for
it (the estimator waits for slam/pose). A restarted mapper reloads the snapshot when it belongs to this run
(same vehicle, map, seed and grid layout, and the first scan is not older than the snapshot: sim time going
backwards means a new run) and goes on from it.
"""

from __future__ import annotations

import bisect
import contextlib
import logging
import math
import os
import threading
import time
from collections import deque

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.config import service_state_dir
from quadscout.common.geometry import wrap_angle
from quadscout.common.grids import GridSpec
from quadscout.common.mapio import save_map_server
from quadscout.common.node import Node, run_service
from quadscout.services.mapper import csm
from quadscout.services.mapper.mapper import Mapper, extrapolate_pose
from quadscout.services.mapper.params import MapperParams
from quadscout.services.mapper.persistence import load_state, read_meta, state_arrays, write_state

log = logging.getLogger("quadscout.mapper")

SNAPSHOT = "mapper.npz"
MAP_PGM = "map.pgm"
POSE_HISTORY = 2.0  # s of state/pose kept for the prior look-up
TIMING_WINDOW = 400  # scans over which the median time per scan is taken
# parameters that define the grid: a snapshot made with others cannot be continued
GRID_FIELDS = ("resolution", "levels", "p_occupied", "p_free", "log_odds_clamp", "max_size")




def slam_covariance(cov: np.ndarray, params: MapperParams) -> np.ndarray:
    """The published covariance: inflation x the matcher's (optimistic) one + diag of the floors squared.

    Adding the floors keeps the matrix positive definite and makes every variance at least the floor's."""
    floor = np.diag([params.pose_sigma_floor_xy ** 2, params.pose_sigma_floor_xy ** 2,
                     params.pose_sigma_floor_yaw ** 2])
    out = params.pose_cov_inflation * np.asarray(cov, np.float64) + floor
    return 0.5 * (out + out.T)


def lidar_height(z: float, roll: float, pitch: float, offset_z: float) -> float:
    """Height (m) of the LIDAR origin above the floor for the body at height z with roll/pitch (rad):
    z + (R(roll, pitch) [0, 0, offset_z])_z = z + cos(roll) cos(pitch) offset_z."""
    return z + math.cos(roll) * math.cos(pitch) * offset_z


class MapperService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: MapperParams = node.cfg.service("mapper")
        st = node.cfg.stack
        self.meta = {"vehicle": st.vehicle, "map": str(st.map), "seed": int(st.seed),
                     **{k: getattr(self.params, k) for k in GRID_FIELDS}}
        # this stack's own folder (never another stack's, docs/architecture.md "Restarts") unless set
        self.snapshot_dir = self.params.snapshot_dir or str(service_state_dir(node.cfg, "mapper"))
        os.makedirs(self.snapshot_dir, exist_ok=True)
        self.snapshot_path = os.path.join(self.snapshot_dir, SNAPSHOT)
        self.expected_beams = self.params.expected_beams or None
        self.angle_spec: tuple[float, float] | None = None  # (angle_min, angle_increment) of the first scan
        self.lidar_z = float(node.cfg.vehicle.lidar_mount[2])  # the LIDAR under the body (m)
        self.mapper = self._new_mapper()
        self.pending: Mapper | None = None  # a snapshot loaded at start, adopted or dropped at the first scan
        self.pose_stamps: deque[float] = deque()
        # per pose_stamps entry: ((x, y, z, roll, pitch, yaw), (vx, vy, vz) m/s world)
        self.poses: deque[tuple[tuple[float, ...], tuple[float, float, float]]] = deque()
        self.first_pose_stamp: float | None = None
        self.pose_sigma = math.nan  # x/y std of the newest state/pose (NaN: it carries no covariance)
        self.fix: tuple[float, np.ndarray, np.ndarray] | None = None  # newest unused UWB fix (stamp, xy, cov)
        self.times: deque[float] = deque(maxlen=TIMING_WINDOW)
        self.last_scan_stamp = -math.inf
        self.saved_scans = -1  # mapper.n_scans at the last snapshot
        self._writer: threading.Thread | None = None  # the snapshot being written, if any
        c = node.counters
        for name in ("scans", "matched", "map_updates", "dropped_no_pose", "dropped_bad", "bad_length",
                     "bad_angles", "bad_values", "stale_prior", "maps_published", "snapshots",
                     "snapshot_errors", "snapshots_deferred", "resumed", "time_backwards", "bad_pose",
                     "waiting_for_estimator", "bad_fix", "uwb_fixes", "loops", "loop_tries", "corrections",
                     "map_shifts", "graph_errors"):
            c[name] = 0
        for name in ("scan_ms", "scan_ms_median", "scan_ms_max", "snapshot_ms", "snapshot_copy_ms", "graph_ms",
                     "graph_ms_max", "render_ms", "render_ms_max", "graph_wait_ms_max", "map_offset_x",
                     "map_offset_y"):
            c[name] = 0.0
        self._warm_up()
        self._load_snapshot()

    def _new_mapper(self) -> Mapper:
        """The live mapper: the pose graph on its worker thread, in the UWB fixes' frame (state/uwb_fix)."""
        m = Mapper(self.params, self.expected_beams, self.lidar_z, threaded=True)
        m.correction_delay = self.params.correction_delay if self.node.cfg.stack.lockstep else None
        return m

    # --- start-up -----------------------------------------------------------------------------------
    def _warm_up(self) -> None:
        """Compile (or load from the numba cache) the grid update and matcher kernels before going alive:
        two scans of a 6 m x 4 m box on a throwaway Mapper, then an int8 export."""
        t0 = time.perf_counter()
        m = Mapper(self.params, lidar_z=self.lidar_z)
        a = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 1081)
        for x in (2.0, 2.05):
            d = np.cos(a), np.sin(a)
            with np.errstate(divide="ignore"):
                tx = np.where(d[0] > 0, (6.0 - x) / d[0], -x / d[0])
                ty = np.where(d[1] > 0, (4.0 - 2.0) / d[1], -2.0 / d[1])
            r = np.minimum(np.abs(tx), np.abs(ty))
            m.process_scan(r, a, (x, 2.0, 0.0), stamp=0.0)
        m.occupancy(0)
        # the correlative search (a poor fit, a loop search) compiles on its first call: not mid-flight
        g, lv = m.grid, m.grid.levels[-1]
        csm.search(lv.prob, g.origin_x, g.origin_y, lv.resolution, np.ascontiguousarray(r * np.cos(a)),
                   np.ascontiguousarray(r * np.sin(a)), np.array([2.05, 2.0, 0.0]), 0.2, 0.1)
        m.close()
        log.info("mapper: matcher ready (%.2f s)", time.perf_counter() - t0)

    def _load_snapshot(self) -> None:
        if not self.params.resume or not os.path.exists(self.snapshot_path):
            return
        try:
            meta = read_meta(self.snapshot_path)
            if meta != self.meta:
                log.info("mapper: %s is another run's (%s): starting afresh", self.snapshot_path, meta)
                return
            m = load_state(self.snapshot_path, self.expected_beams)
        except (OSError, ValueError, KeyError) as e:
            log.warning("mapper: cannot read %s (%s): starting afresh", self.snapshot_path, e)
            return
        if m.grid is None:
            return
        m.params = self.params  # the grid layout matches (meta); the matcher settings are this config's
        m.expected_beams = self.expected_beams
        m.lidar_z = self.lidar_z
        self.pending = m
        log.info("mapper: snapshot of t=%.2f loaded (%d scans); resumed if the first scan is not older",
                 m.last_stamp, m.n_scans)

    def _decide_resume(self, stamp: float) -> None:
        """At the first scan: continue the loaded snapshot unless sim time went backwards (a new run)."""
        m, self.pending = self.pending, None
        if m is None:
            return
        if stamp + 1e-9 >= m.last_stamp:
            self.mapper.close()
            self.mapper = m
            self.node.counters["resumed"] = 1
            log.info("mapper: resumed from the snapshot of t=%.2f at t=%.2f (%d scans, %d map updates)",
                     m.last_stamp, stamp, m.n_scans, m.n_updates)
        else:
            log.info("mapper: snapshot of t=%.2f is newer than the first scan (t=%.2f): a new run, starting "
                     "afresh", m.last_stamp, stamp)
            self._discard_snapshot()

    def _discard_snapshot(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.remove(self.snapshot_path)

    # --- inputs -------------------------------------------------------------------------------------
    def on_pose(self, msg: M.PoseEstimate) -> None:
        t = msg.header.stamp
        p = msg.position
        vals = (float(p[0]), float(p[1]), float(p[2]), float(msg.roll), float(msg.pitch), float(msg.yaw))
        if not all(math.isfinite(v) for v in vals):
            self.node.counters["bad_pose"] += 1
            return
        if self.first_pose_stamp is None:
            self.first_pose_stamp = t
        names = msg.state_names
        nx, ny = ("px", "py") if "px" in names else ("x", "y")
        if nx in names and ny in names and msg.covariance.shape == (len(names), len(names)):
            ix, iy = names.index(nx), names.index(ny)
            self.pose_sigma = math.sqrt(max(float(msg.covariance[ix, ix]), float(msg.covariance[iy, iy]), 0.0))
        v = msg.velocity
        vel = (float(v[0]), float(v[1]), float(v[2]))
        if self.pose_stamps and t < self.pose_stamps[-1]:  # out of order (free-running) or a new run
            i = bisect.bisect_right(self.pose_stamps, t)
            self.pose_stamps.insert(i, t)
            self.poses.insert(i, (vals, vel))
        else:
            self.pose_stamps.append(t)
            self.poses.append((vals, vel))
        while self.pose_stamps and self.pose_stamps[0] < self.pose_stamps[-1] - POSE_HISTORY:
            self.pose_stamps.popleft()
            self.poses.popleft()

    def on_uwb_fix(self, msg: M.UwbFix) -> None:
        """A UWB fix (world = the anchors' frame): kept until the next scan pairs it with its pose."""
        p = msg.position
        cov = np.asarray(msg.covariance, np.float64)[:2, :2]
        if not (math.isfinite(float(p[0])) and math.isfinite(float(p[1])) and np.isfinite(cov).all()):
            self.node.counters["bad_fix"] += 1
            return
        try:
            np.linalg.cholesky(0.5 * (cov + cov.T))
        except np.linalg.LinAlgError:
            self.node.counters["bad_fix"] += 1
            return
        # the RMS range residual of the fix says how well its ranges agree: a blocked anchor's long range
        # shows there, where the geometric covariance (from the nominal range noise) does not
        res = float(msg.residual) if math.isfinite(float(msg.residual)) else 0.0
        self.fix = (float(msg.header.stamp), np.array([float(p[0]), float(p[1])]),
                    0.5 * (cov + cov.T) + np.eye(2) * res ** 2)

    def _fix_for(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The newest unused UWB fix as the body's position at the scan's stamp (carried by state/pose's
        velocity over the gap, at most max_prior_age), with its covariance; each fix once."""
        if self.fix is None or self.mapper.grid is None:
            return None
        t, xy, cov = self.fix
        if t > stamp + 1e-9 or stamp - t > self.params.max_prior_age:
            return None
        self.fix = None
        i = bisect.bisect_right(self.pose_stamps, stamp + 1e-9)
        v = self.poses[i - 1][1] if i else (0.0, 0.0, 0.0)
        self.node.counters["uwb_fixes"] += 1
        return xy + np.array([v[0], v[1]]) * (stamp - t), cov

    def _report_graph(self) -> None:
        """The back end's figures into the heartbeat, and a log line per loop closed."""
        m, c = self.mapper, self.node.counters
        b = m.backend
        if b is None:
            return
        for j, k in m.new_loops:
            kf = b.graph.keyframes
            log.info("mapper: loop closed between keyframe %d (t=%.2f) and %d (t=%.2f); map correction %d, "
                     "keyframes moved up to %.3f m", j, kf[j].stamp, k, kf[k].stamp, m.n_corrections,
                     m.last_move[0])
        m.new_loops.clear()
        c["loops"] = b.n_loops
        c["loop_tries"] = b.graph.n_loop_tries
        c["corrections"] = m.n_corrections
        c["graph_ms"] = round(b.optimise_ms, 2)
        c["graph_ms_max"] = round(b.optimise_ms_max, 2)
        c["render_ms"] = round(b.render_ms, 2)
        c["graph_errors"] = b.errors
        c["map_shifts"] = b.n_shifts
        c["render_ms_max"] = round(b.render_ms_max, 2)
        c["graph_wait_ms_max"] = round(m.wait_ms_max, 2)
        c["map_offset_x"] = round(float(b.offset[0]), 4)
        c["map_offset_y"] = round(float(b.offset[1]), 4)

    def prior_at(self, stamp: float) -> tuple[float, tuple[float, ...]] | None:
        """(stamp of the pose, (x, y, z, roll, pitch, yaw)) of the newest state/pose at or before `stamp` (s),
        carried forward to `stamp` with its velocity and the yaw rate since the pose before it (at most
        max_prior_age); None if there is none."""
        i = bisect.bisect_right(self.pose_stamps, stamp + 1e-9)
        if i == 0:
            return None
        t, (pose, velocity) = self.pose_stamps[i - 1], self.poses[i - 1]
        dt = min(stamp - t, self.params.max_prior_age)
        if dt <= 1e-9:
            return t, pose
        yaw_rate = 0.0
        if i >= 2 and 0.0 < t - self.pose_stamps[i - 2] <= self.params.max_prior_age:
            yaw_rate = float(wrap_angle(pose[5] - self.poses[i - 2][0][5])) / (t - self.pose_stamps[i - 2])
        return t, extrapolate_pose(pose, velocity, yaw_rate, dt)

    def _estimator_ready(self, stamp: float) -> bool:
        """The map's frame is the prior at its first scan: wait until the estimator has converged (its x/y std
        below map_start_sigma; a state/pose without covariance counts as converged) or map_start_timeout."""
        p = self.params
        if self.first_pose_stamp is None:
            return False
        waited = stamp - self.first_pose_stamp
        if waited < p.map_start_wait:
            return False
        return not self.pose_sigma > p.map_start_sigma or waited >= p.map_start_timeout  # NaN std: converged

    def _reject(self, kind: str, why: str, stamp: float) -> None:
        c = self.node.counters
        c[kind] += 1
        c["dropped_bad"] += 1
        if c[kind] == 1:
            log.warning("mapper: dropped a scan at t=%.3f (%s; further ones only counted as %s)", stamp, why, kind)

    def _check_spec(self, msg: M.LaserScan) -> bool:
        n = len(msg.ranges)
        t = msg.header.stamp
        if self.expected_beams is not None and n != self.expected_beams:
            self._reject("bad_length", f"{n} beams, expected {self.expected_beams}", t)
            return False
        amin, inc = float(msg.angle_min), float(msg.angle_increment)
        if not (math.isfinite(amin) and math.isfinite(inc) and inc > 0 and inc * (n - 1) <= 2 * math.pi + 1e-6):
            self._reject("bad_angles", f"angle spec min {amin} increment {inc} over {n} beams is not one turn", t)
            return False
        if self.angle_spec is not None and (abs(amin - self.angle_spec[0]) > 1e-6
                                            or abs(inc - self.angle_spec[1]) > 1e-9):
            self._reject("bad_angles", f"angle spec ({amin}, {inc}) differs from the first scan's "
                                       f"{self.angle_spec}", t)
            return False
        return True

    def on_scan(self, msg: M.LaserScan) -> None:
        node, c = self.node, self.node.counters
        stamp = msg.header.stamp
        c["scans"] += 1
        if not self._check_spec(msg):
            return
        prior = self.prior_at(stamp)
        if prior is None:
            c["dropped_no_pose"] += 1
            return
        if stamp < self.last_scan_stamp - 1e-9:
            c["time_backwards"] += 1
            log.warning("mapper: scan at t=%.3f after one at t=%.3f: sim time went backwards, a new run; "
                        "starting a new map", stamp, self.last_scan_stamp)
            self.mapper.close()
            self.mapper = self._new_mapper()
            self.saved_scans = -1
        if self.pending is not None:
            self._decide_resume(stamp)
        if self.mapper.grid is None and not self._estimator_ready(stamp):
            c["waiting_for_estimator"] += 1
            return
        pose_stamp, (x, y, z, roll, pitch, yaw) = prior
        if stamp - pose_stamp > self.params.max_prior_age:
            c["stale_prior"] += 1
        n = len(msg.ranges)
        ranges = np.asarray(msg.ranges, np.float64)
        # the message's own limits: "no return" reads range_max; below range_min is invalid. Both → no return.
        with np.errstate(invalid="ignore"):
            ranges = np.where((ranges >= msg.range_max) | ((ranges < msg.range_min) & (ranges >= 0)), np.inf,
                              ranges)
        angles = msg.angles()
        height = lidar_height(z, roll, pitch, self.lidar_z)
        t0 = time.perf_counter()
        fix = self._fix_for(stamp)
        try:
            pose, cov = self.mapper.process_scan(ranges, angles, (x, y, yaw), roll=roll, pitch=pitch,
                                                 stamp=stamp, height=height, position_fix=fix)
        except ValueError as e:
            self._reject("bad_values", str(e), stamp)
            return
        ms = (time.perf_counter() - t0) * 1e3
        self._report_graph()
        if self.expected_beams is None:
            self.expected_beams = n
            self.mapper.expected_beams = n
        if self.angle_spec is None:
            self.angle_spec = (float(msg.angle_min), float(msg.angle_increment))
        self.last_scan_stamp = stamp
        self.times.append(ms)
        c["matched"] += 1
        c["map_updates"] = self.mapper.n_updates
        c["scan_ms"] = round(ms, 3)
        if c["matched"] % 10 == 0 or c["matched"] < 10:  # (len(self.times) stops growing at the window)
            c["scan_ms_median"] = round(float(np.median(self.times)), 3)
        c["scan_ms_max"] = round(max(float(c["scan_ms_max"]), ms), 3)
        node.publish(K.SLAM_POSE, M.SlamPose(node.header("world", stamp=stamp), float(pose[0]), float(pose[1]),
                                             float(pose[2]), slam_covariance(cov, self.params),
                                             float(self.mapper.last_score), int(self.mapper.n_corrections)))

    # --- timers ---------------------------------------------------------------------------------------
    def on_map_tick(self, stamp: float) -> None:
        if self.mapper.grid is None:
            return
        spec, data = self.mapper.occupancy(0)
        self.node.publish(K.MAP_GRID, M.OccupancyGrid(self.node.header("world", stamp=stamp), spec.resolution,
                                                      spec.origin_x, spec.origin_y, data), latched=True)
        self.node.counters["maps_published"] += 1

    def on_snapshot_tick(self, stamp: float) -> None:
        self.snapshot()

    def snapshot(self, *, wait: bool = False) -> None:
        """Copy the mapper's state and its int8 map here, then write them (npz, atomically, then the map_server
        pair) on a writer thread; with `wait`, until every write is done. Only when scans came in since the
        last one. If the last snapshot is still being written, this one waits for the next period (counted as
        deferred)."""
        if wait and self._writer is not None:
            self._writer.join()
        m = self.mapper
        if m.grid is None or m.n_scans == self.saved_scans:
            return
        if self._writer is not None and self._writer.is_alive():
            self.node.counters["snapshots_deferred"] += 1
            return
        t0 = time.perf_counter()
        arrays = state_arrays(m, self.meta)
        spec, data = m.occupancy(0)
        self.saved_scans = m.n_scans
        self.node.counters["snapshot_copy_ms"] = round((time.perf_counter() - t0) * 1e3, 2)
        self._writer = threading.Thread(target=self._write_snapshot, args=(arrays, spec, data), daemon=True,
                                        name="mapper-snapshot")
        self._writer.start()
        if wait:
            self._writer.join()

    def _write_snapshot(self, arrays: dict[str, np.ndarray], spec: GridSpec, data: np.ndarray) -> None:
        """The writer thread: the npz, then the map_server pair."""
        c = self.node.counters
        t0 = time.perf_counter()
        try:
            write_state(self.snapshot_path, arrays)
            save_map_server(os.path.join(self.snapshot_dir, MAP_PGM), spec, data)
        except OSError as e:
            c["snapshot_errors"] += 1
            self.saved_scans = -1  # try again at the next period
            log.warning("mapper: snapshot to %s failed: %s", self.snapshot_dir, e)
            return
        c["snapshots"] += 1
        c["snapshot_ms"] = round((time.perf_counter() - t0) * 1e3, 2)

    def on_shutdown(self) -> None:
        self.mapper.close()
        self.snapshot(wait=True)
        if self.mapper.grid is not None:
            log.info("mapper: %d scans, %d map updates; snapshot in %s", self.mapper.n_scans,
                     self.mapper.n_updates, self.snapshot_dir)


def setup(node: Node) -> MapperService:
    svc = MapperService(node)
    # state/pose first: at equal stamps the runtime handles subscriptions in this order, so a scan's prior
    # includes the pose of its own stamp
    node.subscribe(K.STATE_POSE, svc.on_pose)
    node.subscribe(K.STATE_UWB_FIX, svc.on_uwb_fix)
    node.subscribe(K.SENSOR_SCAN, svc.on_scan, queue="latest")
    node.timer(svc.params.map_period, svc.on_map_tick)
    node.timer(svc.params.snapshot_period, svc.on_snapshot_tick)
    return svc


def main(argv: list[str] | None = None) -> int:
    return run_service("mapper", setup, argv)
