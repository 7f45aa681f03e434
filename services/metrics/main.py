"""The metrics service: measures the run against ground truth and writes the run folder (docs/metrics.md).

Reads sim/truth, sim/collision, map/grid, state/pose, slam/pose and mission/status into a MetricsAccumulator;
publishes live values on metrics/summary every `summary_period` of sim time. When mission/status says the
mission has ended and the vehicle has come to rest (disarmed and still for `rest_time`, or `rest_timeout` after
the end: a vehicle that falls after its mission "landed" has its impact counted) — or, failing that, when the
service shuts down — it writes, once, the run folder
`out_dir`: the figures and the final map first, report.json last. Every file is written to a temporary name
and renamed, so a reader (or a kill -9) never leaves half a file; a complete report.json means the folder is
complete.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.metadata
import json
import logging
import math
import os
import platform
import time
from array import array
from pathlib import Path

import numpy as np

from quadscout.common import grids
from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.config import service_state_dir
from quadscout.common.grids import GridSpec
from quadscout.common.mapio import save_map_server, write_json_atomic
from quadscout.common.node import Node, run_service
from quadscout.common.snapshot import load_snapshot, save_snapshot
from quadscout.common.world import load_world
from quadscout.services.metrics.accumulator import MetricsAccumulator, TruthGrids, json_safe
from quadscout.services.metrics.params import MetricsParams

log = logging.getLogger("quadscout.metrics")

REPORT = "report.json"
SNAPSHOT = "metrics.pkl"
SNAPSHOT_VERSION = 1
# the service's own state a snapshot keeps (beside the accumulator's)
# (time.monotonic is the machine's clock, so the earlier run's wall times still measure the run)
SNAPSHOT_FIELDS = ("_grid", "_grid_fed", "_grid_fed_stamp", "_first_truth", "_last_truth", "truth_gaps",
                   "_snapshot_t", "_partial_t", "_wall_first", "_wall_last", "_wall_start", "_ended_at")
FIGURES = ("trajectory.png", "heatmap.png", "coverage.png")
MAP_BASENAME = "map"  # map.pgm + map.yaml (ROS map_server)
VERSIONED = ("numpy", "scipy", "pybullet", "eclipse-zenoh", "msgpack", "matplotlib", "numba")


def yaw_of(q: np.ndarray) -> float:
    """Yaw (rad) of a quaternion (x, y, z, w): the z-rotation of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    x, y, z, w = (float(v) for v in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def grid_spec(msg: M.OccupancyGrid) -> GridSpec:
    h, w = msg.data.shape
    return GridSpec(float(msg.origin_x), float(msg.origin_y), float(msg.resolution), int(w), int(h))


@functools.cache  # constant for the process, and importlib.metadata takes ~0.1-0.3 s (every partial report)
def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in VERSIONED:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


class MetricsService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: MetricsParams = node.cfg.service("metrics")
        grids.warm_up()  # numba: the map's class counts, compiled (or loaded) before going alive
        st = node.cfg.stack
        self.world = load_world(st.map)
        if not 0 <= st.start < len(self.world.starts):
            raise ValueError(f"stack.start {st.start}: {self.world.name} has only "
                             f"{len(self.world.starts)} start poses")
        start = self.world.starts[st.start]
        self.truth = TruthGrids.from_world(self.world, (start.x, start.y), self.params,
                                           body_half_height=node.cfg.vehicle.rest_height)
        self.acc = MetricsAccumulator(self.truth, self.params)
        self.out_dir = Path(self.params.out_dir).resolve() if self.params.out_dir else None
        self.written: str | None = None  # why the report was written ("mission ended", "shutdown")
        self._grid: M.OccupancyGrid | None = None  # the newest map/grid
        self._grid_fed = True  # whether the newest grid has gone into the accumulator
        self._grid_fed_stamp = -math.inf
        self._ended_at: float | None = None  # stamp of the first mission/status that said the mission ended
        self._first_truth: float | None = None
        self._last_truth: float | None = None
        self._wall_first: float | None = None
        self._wall_last: float | None = None
        self._wall_start = time.monotonic()
        for name in ("truth", "collisions", "maps", "maps_evaluated", "estimates", "slam_poses",
                     "mission_status", "snapshots", "snapshot_errors", "partial_reports", "resumed"):
            node.counters[name] = 0
        node.counters["map_ms"] = 0.0
        node.counters["report_written"] = 0
        self.truth_gaps: list[tuple[float, float]] = []  # sim time (s) with no truth (a restart of this service)
        self._snapshot_t = -math.inf
        self._partial_t = -math.inf
        self.snapshot_path = service_state_dir(node.cfg, "metrics") / SNAPSHOT
        if self.out_dir is not None:
            log.info("metrics: the run folder is %s", self.out_dir)
        self.resume()

    # ----- snapshots: a restarted metrics service goes on with its accumulators -----
    def _state(self) -> dict:
        acc = {k: _packed(v) for k, v in vars(self.acc).items() if k not in ("truth", "params")}
        own = {k: getattr(self, k) for k in SNAPSHOT_FIELDS}
        return {"meta": self._meta(), "acc": acc, "service": own,
                "counters": {k: v for k, v in self.node.counters.items() if isinstance(v, int | float)}}

    def _meta(self) -> dict:
        st = self.node.cfg.stack
        return {"map": self.world.path, "start": st.start, "seed": st.seed, "vehicle": st.vehicle,
                "version": SNAPSHOT_VERSION}

    def snapshot(self) -> None:
        """Save the accumulators and the service's own state in the stack's state folder (tmp + rename)."""
        try:
            save_snapshot(self.snapshot_path, self._state())
        except Exception as e:  # a failed snapshot costs a restart its history, never the run
            self.node.counters["snapshot_errors"] += 1
            log.warning("metrics: snapshot to %s failed: %s", self.snapshot_path, e)
            return
        self.node.counters["snapshots"] += 1

    def resume(self) -> bool:
        """A restart (Node.is_restart) goes on from the snapshot of this run; a first start discards one left in
        the folder."""
        try:
            state = load_snapshot(self.snapshot_path, self.node.is_restart(), self._meta())
            if state is None:
                return False
            for k, v in state["acc"].items():
                setattr(self.acc, k, _unpacked(v))
            for k in SNAPSHOT_FIELDS:
                setattr(self, k, state["service"][k])
            for k, v in state["counters"].items():
                self.node.counters[k] = v
        except Exception as e:  # a damaged snapshot: start afresh and say so (the report will say it joined late)
            self.acc = MetricsAccumulator(self.truth, self.params)
            log.warning("metrics: cannot resume from %s (%s: %s): starting afresh", self.snapshot_path,
                        type(e).__name__, e)
            return False
        self.node.counters["resumed"] = 1
        log.warning("metrics: resumed after a restart from the snapshot of t=%s (%d truth samples)",
                    self._last_truth, len(self.acc._t))
        return True

    # ----- inputs -----
    def on_truth(self, msg: M.Truth) -> None:
        t = msg.header.stamp
        now = time.monotonic()
        if self._first_truth is None:
            self._first_truth, self._wall_first = t, now
        elif self._last_truth is not None and t - self._last_truth > self.params.max_truth_gap:
            self.truth_gaps.append((self._last_truth, t))
        self._last_truth, self._wall_last = t, now
        self.acc.on_truth(t, msg.position, yaw_of(msg.orientation), msg.velocity, bool(msg.armed))
        self.node.counters["truth"] += 1
        if self._ended_at is not None and self.written is None and (
                self.acc.at_rest or t - self._ended_at >= self.params.rest_timeout):
            log.info("metrics: %s at t=%.3f: writing the report",
                     "the vehicle is at rest" if self.acc.at_rest else "not at rest after the rest timeout", t)
            self.finish("mission ended")

    def on_collision(self, msg: M.Collision) -> None:
        self.acc.on_collision(msg.header.stamp, msg.position, msg.other, float(msg.speed))
        self.node.counters["collisions"] += 1

    def on_grid(self, msg: M.OccupancyGrid) -> None:
        self._grid, self._grid_fed = msg, False
        self.node.counters["maps"] += 1
        if msg.header.stamp - self._grid_fed_stamp >= self.params.map_period:
            self._feed_grid()

    def _feed_grid(self) -> None:
        """Coverage of the newest grid (14–23 ms for a large map: hence the map_period throttle)."""
        msg = self._grid
        if msg is None or self._grid_fed:
            return
        t0 = time.perf_counter()
        self.acc.on_map(grid_spec(msg), msg.data, msg.header.stamp)
        self.node.counters["map_ms"] = round((time.perf_counter() - t0) * 1e3, 3)
        self.node.counters["maps_evaluated"] += 1
        self._grid_fed, self._grid_fed_stamp = True, msg.header.stamp

    def on_pose(self, msg: M.PoseEstimate) -> None:
        self.acc.on_estimate(msg.header.stamp, msg.position, msg.yaw)
        self.node.counters["estimates"] += 1

    def on_slam_pose(self, msg: M.SlamPose) -> None:
        self.acc.on_slam_pose(msg.header.stamp, (msg.x, msg.y), msg.yaw)
        self.node.counters["slam_poses"] += 1

    def on_mission_status(self, msg: M.MissionStatus) -> None:
        self.acc.on_mission_status(msg.header.stamp, msg.phase, msg.reason or None,
                                   msg.success if msg.ended else None)
        self.node.counters["mission_status"] += 1
        if msg.ended and self._ended_at is None:
            self._ended_at = msg.header.stamp
            log.info("metrics: the mission has ended at t=%.3f (%s): the report follows once the vehicle is at "
                     "rest", msg.header.stamp, msg.reason or msg.phase)

    def on_tick(self, stamp: float) -> None:
        if not self._grid_fed and stamp - self._grid_fed_stamp >= self.params.map_period:
            self._feed_grid()
        p = self.params
        if self.written is None and stamp - self._snapshot_t >= p.snapshot_period - 1e-9:
            self._snapshot_t = stamp
            self.snapshot()
        if (self.written is None and p.partial_report_period > 0 and self.out_dir is not None
                and self._first_truth is not None and stamp - self._partial_t >= p.partial_report_period - 1e-9):
            self._partial_t = stamp
            self.write_partial()
        values = dict(self.acc.live_values())
        values["report_written"] = self.written is not None
        self.node.publish(K.METRICS_SUMMARY, M.MetricsReport(self.node.header(), _json_safe_scalars(values)))

    def on_shutdown(self) -> None:
        if self.written is None:
            self.finish("shutdown")

    def write_partial(self) -> None:
        """report.json of the run so far, marked incomplete (run.complete false, written_on "partial"): what a
        killed stack leaves. No figures (the final report writes them)."""
        try:
            rep = self.acc.report()
            info = self.run_info("partial")
            info["complete"] = False
            info["files"], info["errors"] = [REPORT], {}
            rep["run"] = info
            rep["config"] = self.node.cfg.to_dict()
            self.out_dir.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.out_dir / REPORT, json_safe(rep))
        except Exception as e:  # a partial report must never cost the run
            log.warning("metrics: partial report failed: %s: %s", type(e).__name__, e)
            return
        self.node.counters["partial_reports"] += 1

    # ----- the run folder -----
    def run_info(self, why: str) -> dict:
        st = self.node.cfg.stack
        wall = (self._wall_last - self._wall_first) if self._wall_first is not None else 0.0
        sim = (self._last_truth - self._first_truth) if self._first_truth is not None else 0.0
        late = self._first_truth is not None and self._first_truth > self.params.late_join
        return {
            "written_on": why,
            "complete": not late and self._first_truth is not None,
            "map": self.world.name,
            "map_path": self.world.path,
            "start": st.start,
            "seed": st.seed,
            "vehicle": st.vehicle,
            "first_truth_stamp": self._first_truth,
            "last_truth_stamp": self._last_truth,
            "sim_time_s": sim,
            "wall_time_s": wall,  # from the first truth sample to the last, as this service saw them
            "real_time_factor": sim / wall if wall > 0 else None,
            "service_uptime_s": time.monotonic() - self._wall_start,
            "resumed": bool(self.node.counters.get("resumed", 0)),  # this service was restarted mid-run
            "truth_gaps": [list(g) for g in self.truth_gaps],  # sim time spans with no truth (s)
            "pid": os.getpid(),
            "versions": dict(versions()),
            "counters": {k: v for k, v in self.node.counters.items() if isinstance(v, int | float | str)},
        }

    def finish(self, why: str) -> None:
        """Write the run folder once (idempotent): figures and map first, report.json last, each atomic."""
        if self.written is not None:
            return
        self.written = why
        self.node.counters["report_written"] = 1
        self._feed_grid()  # the final map counts, throttled or not
        if self.out_dir is None:
            return
        out = self.out_dir
        report_path = out / REPORT
        info = self.run_info(why)
        if not info["complete"] and report_path.exists() and not self._partial_here(report_path):
            log.warning("metrics: joined mid-run (first truth at t=%s); keeping the report already in %s",
                        self._first_truth, out)
            return
        t0 = time.monotonic()
        out.mkdir(parents=True, exist_ok=True)
        rep = self.acc.report()
        files, errors = self._write_figures(out, rep)
        last = self._grid
        if last is not None:
            try:
                pgm = str(out / f"{MAP_BASENAME}.pgm")
                save_map_server(pgm, grid_spec(last), np.asarray(last.data, np.int8))
                files += [f"{MAP_BASENAME}.pgm", f"{MAP_BASENAME}.yaml"]
            except Exception as e:  # a failed export must not cost the report
                errors["map"] = f"{type(e).__name__}: {e}"
        info["files"] = [*files, REPORT]
        info["errors"] = errors
        info["write_s"] = time.monotonic() - t0
        rep["run"] = info
        rep["config"] = self.node.cfg.to_dict()
        write_json_atomic(report_path, json_safe(rep))
        log.info("metrics: wrote %s (%s; %d files, %.2f s)%s", report_path, why, len(info["files"]),
                 info["write_s"], f"; errors: {errors}" if errors else "")

    @staticmethod
    def _partial_here(path: Path) -> bool:
        """Whether the report at `path` is a partial one (which a final report always replaces)."""
        try:
            return json.loads(path.read_text()).get("run", {}).get("written_on") == "partial"
        except (OSError, ValueError, AttributeError):
            return False

    def _write_figures(self, out: Path, rep: dict) -> tuple[list[str], dict[str, str]]:
        # matplotlib only here, at the end of the run: importing it is a second of the service's start-up
        from quadscout.services.metrics import figures

        files: list[str] = []
        errors: dict[str, str] = {}
        t, xy = self.acc.mission_trajectory()
        stops = [(s["x"], s["y"]) for s in rep.get("stops", [])]
        cfg = self.node.cfg
        run = figures.run_title(Path(cfg.stack.map).stem, getattr(cfg.service("navigation"), "algorithm", "?"),
                                cfg.stack.start, len(stops), cfg.stack.seed)
        last = self.acc.last_map
        if last is not None:
            spec, occ, _ = last
            map_title = run
        else:  # no map arrived: draw over the ground truth instead, and say so
            spec, occ = self.truth.spec, np.where(self.truth.occupied, 100, 0).astype(np.int8)
            map_title = f"{run} (over the ground truth: no map arrived)"
        if self.acc.takeoff_stamp is not None and len(t):
            window = (f"time from take-off (t = {t[0]:.1f} s) to "
                      f"{'landing' if self.acc.landing_stamp is not None else 'the end'} (t = {t[-1]:.1f} s); "
                      "time on the ground is not counted")
        else:
            window = "no take-off: every sample counted"
        heat_title = f"{run.rsplit(':', 1)[0]}: {window}"
        curve = rep["coverage"]["curve"]
        jobs = {
            "trajectory.png": lambda p: figures.trajectory_png(p, occ, spec, xy, stops, title=map_title),
            "heatmap.png": lambda p: figures.heatmap_png(
                p, xy, self.truth.bounds, self.params.entropy_bin_size, stamps=t,
                obstacles=(self.truth.spec, self.truth.occupied), title=heat_title),
            "coverage.png": lambda p: figures.coverage_png(
                p, curve["time_s"], curve["coverage"], curve["distance_m"], self.params.coverage_thresholds),
        }
        jobs["trajectory.csv"] = lambda p: write_trajectory_csv(p, t, xy)
        for name, job in jobs.items():
            try:
                job(out / name)
                files.append(name)
            except Exception as e:  # one broken figure must not cost the others or the report
                errors[name] = f"{type(e).__name__}: {e}"
                log.exception("metrics: %s failed", name)
        return files, errors


def _packed(v):
    """A series as a numpy array for pickling (an array('d') pickles ~50x slower), recursively in pose streams."""
    if isinstance(v, array):
        return ("series", np.frombuffer(v, np.float64).copy())
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return ("stream", type(v), {f.name: _packed(getattr(v, f.name)) for f in dataclasses.fields(v)})
    return v


def _unpacked(v):
    if isinstance(v, tuple) and len(v) == 2 and v[0] == "series":
        return array("d", np.asarray(v[1], np.float64).tobytes())
    if isinstance(v, tuple) and len(v) == 3 and v[0] == "stream":
        return v[1](**{k: _unpacked(x) for k, x in v[2].items()})
    return v


def write_trajectory_csv(path: Path, stamps: np.ndarray, xy: np.ndarray) -> None:
    """The true trajectory over the mission window (sim s, world m), atomically (tmp + rename)."""
    tmp = path.with_suffix(".csv.tmp")
    data = np.column_stack([np.asarray(stamps, float), np.asarray(xy, float).reshape(-1, 2)])
    np.savetxt(tmp, data, delimiter=",", header="t,x,y", comments="", fmt="%.4f")
    os.replace(tmp, path)


def _json_safe_scalars(values: dict) -> dict:
    """MetricsReport.values must be finite scalars: drop what is not (NaN before take-off, say)."""
    out = {}
    for k, v in values.items():
        if isinstance(v, bool | int | str):
            out[k] = v
        elif isinstance(v, float | np.floating) and math.isfinite(float(v)):
            out[k] = float(v)
    return out


def setup(node: Node) -> MetricsService:
    svc = MetricsService(node)
    node.subscribe(K.SIM_TRUTH, svc.on_truth)
    node.subscribe(K.SIM_COLLISION, svc.on_collision)
    node.subscribe(K.MAP_GRID, svc.on_grid, queue="latest", latched=True)
    node.subscribe(K.STATE_POSE, svc.on_pose)
    node.subscribe(K.SLAM_POSE, svc.on_slam_pose)
    node.subscribe(K.MISSION_STATUS, svc.on_mission_status)
    node.timer(svc.params.summary_period, svc.on_tick)
    return svc


def main(argv: list[str] | None = None) -> int:
    return run_service("metrics", setup, argv)
