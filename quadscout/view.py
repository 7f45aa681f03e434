"""`quadscout view`: a Rerun view of the running (or replayed) stack (docs/view.md).

    quadscout view [--connect tcp/HOST:PORT] [--save view.rrd] [--duration S]

A client of the router: subscribes to map/grid, state/pose, slam/pose, sensor/scan, sensor/uwb_anchors,
sensor/uwb, nav/goal and metrics/summary, and logs them on the timeline "sim" (header.stamp, s) in a 3-D
world space (ENU, z up, m), entity paths:

    world/map                  the occupancy grid as a textured quad in world coordinates (z = 0)
    world/vehicle              the estimated pose (Transform3D) with body axes (x red = forward)
    world/trajectory/estimate  state/pose positions so far          world/trajectory/slam   slam/pose (x, y)
    world/scan                 the current scan's returns in the world, placed with the estimated pose
    world/uwb/anchors          anchors with their ids                world/uwb/ranges        a line to each anchor heard
    world/goal                 the current destination               world/path              its waypoints (the A* path)
    metrics/coverage, metrics/distance   time series from metrics/summary

Without --save it starts a Rerun viewer (its gRPC server bound to 127.0.0.1 on a free port: nothing on the
network can feed or read it) and streams to it; with --save it writes an .rrd file and needs no screen. With
no display (DISPLAY and WAYLAND_DISPLAY unset) it says so and suggests --save before connecting to anything;
a viewer that dies (no X server, window closed) ends the view with the viewer's own last words.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import open_session
from quadscout.common.config import ConfigError, load_config
from quadscout.common.geometry import rpy_to_quat
from quadscout.debug import add_connection_args

TOPICS = (K.MAP_GRID, K.STATE_POSE, K.SLAM_POSE, K.SENSOR_SCAN, K.SENSOR_UWB_ANCHORS, K.SENSOR_UWB, K.NAV_GOAL,
          K.METRICS_SUMMARY)
TIMELINE = "sim"


def grid_image(data: np.ndarray) -> np.ndarray:
    """Occupancy int8 (−1 unknown, 0–100 %) → RGB uint8: unknown grey, free white, occupied black."""
    occ = data.astype(np.int16)
    grey = np.where(occ < 0, 160, 255 - occ * 255 // 100).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


def grid_quad(origin_x: float, origin_y: float, resolution: float, width: int, height: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (world, m), triangles and texture coordinates of the quad the grid covers.

    Texture v runs down the image rows; row 0 of the grid is its lowest y, so v = 0 sits at y = origin_y.
    """
    x0, y0 = origin_x, origin_y
    x1, y1 = origin_x + width * resolution, origin_y + height * resolution
    verts = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    return verts, tris, uv


def scan_points_world(scan: M.LaserScan, x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """Returns (range_min < r < range_max) of a scan as world points (N, 3), the laser at (x, y, z) facing yaw."""
    r = np.asarray(scan.ranges, dtype=float)
    a = scan.angles() + yaw
    ok = (r > scan.range_min) & (r < scan.range_max) & np.isfinite(r)
    return np.column_stack([x + r[ok] * np.cos(a[ok]), y + r[ok] * np.sin(a[ok]), np.full(int(ok.sum()), z)])


class ViewLogger:
    """Turns decoded quadscout messages into Rerun log calls on one recording stream."""

    def __init__(self, rec: Any, *, scan_period: float = 0.1, trail_period: float = 0.2) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.scan_period = scan_period
        self.trail_period = trail_period
        self.pose: M.PoseEstimate | None = None
        self.anchors: dict[int, np.ndarray] = {}
        self.trail: list[list[float]] = []
        self.slam_trail: list[list[float]] = []
        self.last_scan = -math.inf
        self.last_trail = -math.inf
        self.last_slam = -math.inf
        self.last_vehicle = -math.inf
        self.counts: dict[str, int] = {}
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def _time(self, stamp: float) -> None:
        self.rec.set_time(TIMELINE, duration=float(stamp))

    def handle(self, topic: str, msg: Any) -> None:
        fn = {K.MAP_GRID: self.on_grid, K.STATE_POSE: self.on_pose, K.SLAM_POSE: self.on_slam,
              K.SENSOR_SCAN: self.on_scan, K.SENSOR_UWB_ANCHORS: self.on_anchors, K.SENSOR_UWB: self.on_uwb,
              K.NAV_GOAL: self.on_goal, K.METRICS_SUMMARY: self.on_metrics}.get(topic)
        if fn is None:
            return
        self._time(msg.header.stamp)
        fn(msg)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def on_grid(self, g: M.OccupancyGrid) -> None:
        rr = self.rr
        h, w = g.data.shape
        verts, tris, uv = grid_quad(g.origin_x, g.origin_y, g.resolution, w, h)
        self.rec.log("world/map", rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, vertex_texcoords=uv,
                                            albedo_texture=grid_image(g.data)))

    def on_pose(self, p: M.PoseEstimate) -> None:
        rr = self.rr
        self.pose = p  # every pose places the next scan; the vehicle is drawn at most every trail_period / 4
        pos = [float(v) for v in p.position]
        if p.header.stamp - self.last_vehicle >= self.trail_period / 4:
            self.last_vehicle = p.header.stamp
            self.rec.log("world/vehicle", rr.Transform3D(translation=pos,
                                                         quaternion=rpy_to_quat(p.roll, p.pitch, p.yaw).tolist()))
        if not self.trail:
            self.rec.log("world/vehicle/axes", rr.Arrows3D(vectors=[[0.3, 0, 0], [0, 0.2, 0], [0, 0, 0.2]],
                                                           colors=[[230, 40, 40], [40, 200, 40], [40, 80, 230]]),
                         static=True)
        if p.header.stamp - self.last_trail >= self.trail_period:
            self.last_trail = p.header.stamp
            self.trail.append(pos)
            self.rec.log("world/trajectory/estimate", rr.LineStrips3D([self.trail], colors=[[30, 120, 230]]))

    def on_slam(self, s: M.SlamPose) -> None:
        if s.header.stamp - self.last_slam < self.trail_period:
            return
        self.last_slam = s.header.stamp
        z = float(self.pose.position[2]) if self.pose is not None else 0.0
        self.slam_trail.append([s.x, s.y, z])
        self.rec.log("world/trajectory/slam", self.rr.LineStrips3D([self.slam_trail], colors=[[230, 140, 20]]))

    def on_scan(self, scan: M.LaserScan) -> None:
        if self.pose is None or scan.header.stamp - self.last_scan < self.scan_period:
            return  # no pose to place it with yet, or decimated
        self.last_scan = scan.header.stamp
        p = self.pose
        pts = scan_points_world(scan, float(p.position[0]), float(p.position[1]), float(p.position[2]), p.yaw)
        self.rec.log("world/scan", self.rr.Points3D(pts, radii=0.02, colors=[[220, 30, 30]]))

    def on_anchors(self, a: M.UwbAnchors) -> None:
        self.anchors = {int(i): np.asarray(pos, dtype=float) for i, pos in zip(a.anchor_ids, a.positions, strict=True)}
        self.rec.log("world/uwb/anchors", self.rr.Points3D(a.positions, radii=0.08, colors=[[140, 40, 200]],
                                                           labels=[f"anchor {int(i)}" for i in a.anchor_ids]))

    def on_uwb(self, u: M.UwbRanges) -> None:
        if self.pose is None:
            return
        me = [float(v) for v in self.pose.position]
        strips, labels = [], []
        for i, r in zip(u.anchor_ids, u.ranges, strict=True):
            pos = self.anchors.get(int(i))
            if pos is not None:
                strips.append([me, pos.tolist()])
                labels.append(f"{r:.2f} m")
        self.rec.log("world/uwb/ranges", self.rr.LineStrips3D(strips, labels=labels, colors=[[140, 40, 200]],
                                                              radii=0.01))

    def on_goal(self, g: M.NavGoal) -> None:
        wps = np.asarray(g.waypoints, dtype=float).reshape(-1, 2)
        if len(wps) == 0:
            self.rec.log("world/path", self.rr.Clear(recursive=False))
            self.rec.log("world/goal", self.rr.Clear(recursive=False))
            return
        pts = np.column_stack([wps, np.full(len(wps), g.altitude)])
        self.rec.log("world/path", self.rr.LineStrips3D([pts], colors=[[20, 180, 90]], radii=0.02))
        self.rec.log("world/goal", self.rr.Points3D(pts[-1:], radii=0.12, colors=[[20, 180, 90]],
                                                    labels=[f"goal {g.goal_id}"]))

    def on_metrics(self, m: M.MetricsReport) -> None:
        for name in ("coverage", "distance"):
            v = m.values.get(name)
            if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                self.rec.log(f"metrics/{name}", self.rr.Scalars(float(v)))


def blueprint() -> Any:
    import rerun.blueprint as rrb

    return rrb.Blueprint(rrb.Horizontal(rrb.Spatial3DView(origin="world", name="world"),
                                        rrb.TimeSeriesView(origin="metrics", name="metrics"),
                                        column_shares=[3, 1]))


VIEWER_BIND = "127.0.0.1"  # the viewer's gRPC server: this machine only (rerun's own default is 0.0.0.0)
SAVE_HINT = ("record to a file instead: `quadscout view --save view.rrd`, then open it where there is a "
             "screen: `rerun view.rrd`")


class ViewerError(RuntimeError):
    """The Rerun viewer could not be started or died; the message says why and what to do instead."""


def display_problem(env: dict[str, str] | None = None, platform: str = sys.platform) -> str | None:
    """Why no viewer window can open here, or None. Only X11/Wayland systems need a display variable."""
    env = os.environ if env is None else env
    if platform.startswith(("win", "darwin")):
        return None
    if not (env.get("DISPLAY") or env.get("WAYLAND_DISPLAY") or env.get("WAYLAND_SOCKET")):
        return "no display: DISPLAY and WAYLAND_DISPLAY are unset, so the Rerun viewer cannot open a window"
    return None


def viewer_executable() -> str:
    """The `rerun` command of this environment (rerun-sdk installs it beside the Python executable)."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if not found:
        raise ViewerError(f"no `rerun` executable (the rerun-sdk package installs it); {SAVE_HINT}")
    return found


def viewer_command(executable: str, port: int) -> list[str]:
    """The viewer's command line: its gRPC server on VIEWER_BIND:port only."""
    return [executable, "--bind", VIEWER_BIND, "--port", str(port), "--memory-limit", "75%", "--expect-data-soon"]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind((VIEWER_BIND, 0))
        return sock.getsockname()[1]


def last_lines(path: Path, n: int = 3) -> str:
    """The last n lines of a log, without terminal colour codes."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    text = re.sub(r"\x1b\[[0-9;]*m", "", text)
    return "\n".join("    " + line for line in text.strip().splitlines()[-n:])


class Viewer:
    """A Rerun viewer process of our own, listening on VIEWER_BIND:port, its output in a temporary log.

    It runs in its own session, so it stays open (with what it was sent) after `quadscout view` ends.
    """

    def __init__(self, executable: str, port: int | None = None, start_timeout: float = 30.0,
                 window_grace: float = 1.5) -> None:
        self.port = port or free_port()
        self.log_path = Path(tempfile.gettempdir()) / f"quadscout-view-{os.getpid()}-{self.port}.log"
        with open(self.log_path, "w") as log:  # the child keeps its own descriptor
            self.proc = subprocess.Popen(viewer_command(executable, self.port), stdin=subprocess.DEVNULL,
                                         stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        end = time.monotonic() + start_timeout
        while not self._listening():
            self.check()
            if time.monotonic() > end:
                self.close(kill=True)
                raise ViewerError(f"the Rerun viewer did not listen on {VIEWER_BIND}:{self.port} within "
                                  f"{start_timeout:g} s; {SAVE_HINT}")
            time.sleep(0.1)
        # it listens before it opens its window: one that cannot open (no X server) exits a few ms later,
        # and is best caught before anything is streamed to it
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(window_grace)
        self.check()

    @property
    def url(self) -> str:
        return f"rerun+http://{VIEWER_BIND}:{self.port}/proxy"

    def _listening(self) -> bool:
        with socket.socket() as sock:
            sock.settimeout(0.5)
            return sock.connect_ex((VIEWER_BIND, self.port)) == 0

    def check(self) -> None:
        """Raise ViewerError (with the viewer's last log lines) if the viewer has exited."""
        code = self.proc.poll()
        if code is not None:
            words = last_lines(self.log_path)
            self.close()
            raise ViewerError(f"the Rerun viewer exited with code {code}:\n{words}\n  {SAVE_HINT}")

    def close(self, kill: bool = False) -> None:
        """Remove the log (a viewer still running keeps writing to it unseen); with `kill`, end the viewer."""
        if kill and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)
        with contextlib.suppress(OSError):
            self.log_path.unlink()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadscout view", description="live Rerun view of the stack")
    p.add_argument("--save", default=None, metavar="FILE.rrd",
                   help="write an .rrd recording instead of opening a viewer (no screen needed)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: on Ctrl-C)")
    p.add_argument("--scan-period", type=float, default=0.1, help="log at most one scan per this many sim s")
    add_connection_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.save and (why := display_problem()):
        print(f"error: {why}; {SAVE_HINT}", file=sys.stderr)
        return 2
    import rerun as rr

    try:
        cfg = load_config(args.config, check_services=False)
        keys = K.Keys(args.vehicle or cfg.stack.vehicle)
        session = open_session(cfg.zenoh, connect=args.connect, tool=True)
    except (ConfigError, ConnectionError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rec = rr.RecordingStream("quadscout_view")
    viewer = None
    try:
        if args.save:
            rec.save(args.save, default_blueprint=blueprint())
        else:
            viewer = Viewer(viewer_executable())
            rec.connect_grpc(viewer.url, default_blueprint=blueprint())
    except ViewerError as e:
        session.close()
        print(f"error: {e}", file=sys.stderr)
        return 2
    return follow(args, session, keys, rec, viewer)


def follow(args: argparse.Namespace, session: Any, keys: K.Keys, rec: Any, viewer: Viewer | None) -> int:
    """Log the stack's messages into `rec` until the duration ends, Ctrl-C, or the viewer goes away."""
    view = ViewLogger(rec, scan_period=args.scan_period)
    inbox: deque = deque()
    wake = threading.Event()
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: (stop.set(), wake.set()))

    def on_sample(sample: Any) -> None:  # Zenoh thread: queue only
        inbox.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)))
        wake.set()

    subs = [session.declare_subscriber(keys.data(t), on_sample) for t in TOPICS]
    for reply in session.get(keys.data(K.SENSOR_UWB_ANCHORS), timeout=1.0):  # latched: the current anchors
        if reply.ok is not None:
            on_sample(reply.ok)
    bad = 0
    code = 0
    end = time.monotonic() + args.duration if args.duration > 0 else math.inf
    where = f", saving to {args.save}" if args.save else f", Rerun viewer on {viewer.url}" if viewer else ""
    print(f"viewing {keys.vehicle}{where}", file=sys.stderr, flush=True)
    try:
        while not stop.is_set() and time.monotonic() < end:
            wake.wait(min(0.1, max(0.0, end - time.monotonic())))
            wake.clear()
            if viewer is not None:
                viewer.check()
            while inbox:
                key, payload, enc = inbox.popleft()
                try:
                    msg = M.decode(key, payload, enc)
                except M.DecodeError:
                    bad += 1
                    continue
                for m in M.each_sample(msg):  # state/pose comes in batches
                    view.handle(keys.topic_of(key), m)
    except ViewerError as e:
        print(f"error: {e}", file=sys.stderr)
        code = 2
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        if code == 0:
            rec.flush()
            rec.disconnect()
        if viewer is not None:
            viewer.close()  # the viewer itself stays open, showing what it was sent
    total = sum(view.counts.values())
    print(f"logged {total} messages ({bad} undecodable)" + (f" to {args.save}" if args.save else ""),
          file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
