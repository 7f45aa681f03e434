"""End to end: the real sim, sensors and mapper processes (and the estimator when it has a main) on a map, flown
along a scripted tour; measures the map IoU (metrics' own rules) and the slam/pose error against the truth.

    python benchmarks/mapper_stack.py [--map map2_obstacles] [--speed 1.0] [--estimator auto|real|standin]

This process is the router and stands in for what has no service main yet:
- flight: a Node that arms, climbs to 1 m and flies the waypoints with world-frame cmd/vel (P control on the
  truth position: it is a test harness, not a flier);
- estimator (with --estimator standin, or auto when services/estimator has no main): a Node publishing
  state/pose = truth + a slowly wandering error (0–`--prior-error` m, 1.5°), roll and pitch from the truth.
They take the names of existing services (demo_talker, demo_listener) so the config's service check passes;
`stack.producers` maps the topics to them. Everything runs in lockstep at rtf = max.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import load_config, service_module
from quadscout.common.geometry import quat_to_rpy, wrap_angle
from quadscout.common.node import Node
from quadscout.common.world import load_world
from quadscout.services.metrics import coverage as cov
from quadscout.services.metrics.accumulator import TruthGrids
from quadscout.services.metrics.params import MetricsParams

REPO = Path(__file__).resolve().parent.parent
EST_STANDIN, FLY_STANDIN = "demo_talker", "demo_listener"

# map2_obstacles from start 0 (2.5, 2.5): west corridor, north corridor, the inner rooms, the south corridor
ROUTES = {
    "map2_obstacles": [
        (3.0, 2.5), (3.0, 19.8), (27.5, 19.8), (27.5, 15.5), (7.0, 15.5), (7.0, 7.5), (9.5, 7.5),
        (9.5, 1.2), (20.5, 1.2), (9.5, 1.2), (9.5, 7.5), (17.0, 8.6), (9.5, 7.5), (11.0, 10.5), (11.5, 11.5),
        (24.0, 11.5), (27.0, 11.5), (27.0, 7.5), (20.5, 7.5), (27.0, 7.5), (27.0, 15.5), (27.5, 19.8),
        (34.5, 19.8), (34.5, 2.5), (24.0, 2.5),
    ],
    "map1": [(3.75, 3.0), (5.5, 3.0), (5.5, 10.5), (11.25, 10.5), (11.25, 2.0), (18.75, 2.0), (17.0, 5.0),
             (17.0, 10.5), (20.5, 10.5), (20.5, 8.0)],
}


class Truths:
    """Every sim/truth sample, by stamp (a plain subscriber)."""

    def __init__(self, session, keys) -> None:
        self.by_stamp: dict[float, tuple[float, float, float]] = {}
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.data(K.SIM_TRUTH), self._on)
        self.slam: list[M.SlamPose] = []
        self.sub2 = session.declare_subscriber(keys.data(K.SLAM_POSE), self._on_slam)
        self.est: list[tuple[float, float, float, float, float]] = []  # t, x, y, yaw, yaw std
        self.sub4 = session.declare_subscriber(keys.data(K.STATE_POSE), self._on_est)
        self.beat: M.Heartbeat | None = None
        self.sub3 = session.declare_subscriber(keys.heartbeat("mapper"), self._on_beat)

    def _on(self, s) -> None:
        batch = M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding), M.TruthBatch)
        for m in batch.samples():
            _, _, yaw = quat_to_rpy(m.orientation)
            with self.lock:
                self.by_stamp[round(m.header.stamp, 6)] = (float(m.position[0]), float(m.position[1]), yaw)

    def _on_slam(self, s) -> None:
        m = M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding), M.SlamPose)
        with self.lock:
            self.slam.append(m)

    def _on_est(self, s) -> None:
        batch = M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding), M.PoseEstimateBatch)
        for m in batch.samples():
            with self.lock:
                yaw_sd = math.sqrt(m.covariance[6, 6]) if m.covariance.shape[0] > 6 else math.nan
                self.est.append((m.header.stamp, float(m.position[0]), float(m.position[1]), float(m.yaw), yaw_sd))

    def _on_beat(self, s) -> None:
        self.beat = M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding), M.Heartbeat)


def standin_estimator(node: Node, stop: threading.Event, amplitude: float) -> None:
    def on_truth(m: M.Truth) -> None:
        t = m.header.stamp
        roll, pitch, yaw = quat_to_rpy(m.orientation)
        ex = amplitude * 0.6 * math.sin(0.05 * t)
        ey = amplitude * 0.5 * (1.0 - math.cos(0.04 * t))
        eyaw = math.radians(1.5) * math.sin(0.03 * t)
        node.publish(K.STATE_POSE, M.PoseEstimate(
            node.header("world"), m.position + np.array([ex, ey, 0.0]), np.asarray(m.velocity, float),
            float(roll), float(pitch), float(wrap_angle(yaw + eyaw)), np.zeros((0, 0)), []))

    node.subscribe(K.SIM_TRUTH, on_truth)
    node.start()
    while not stop.is_set():
        node.spin_once(0.02)


class Flier:
    """Arm, climb to `altitude`, fly the waypoints at `speed` facing the direction of travel."""

    def __init__(self, node: Node, route, speed: float, altitude: float = 1.0) -> None:
        self.node, self.route, self.speed, self.alt = node, list(route), speed, altitude
        self.i = 0
        self.state: tuple | None = None
        self.done = threading.Event()
        self.armed = False
        node.subscribe(K.SIM_TRUTH, self.on_truth)
        node.timer(0.02, self.tick)

    def on_truth(self, m: M.Truth) -> None:
        self.state = (m.position.copy(), quat_to_rpy(m.orientation)[2])

    def tick(self, stamp: float) -> None:
        node = self.node
        if not self.armed:
            node.publish(K.CMD_ARM, M.ArmCommand(node.header(), True))
            self.armed = True
        if self.state is None:
            return
        pos, yaw = self.state
        vz = float(np.clip(1.0 * (self.alt - pos[2]), -0.5, 0.5))
        vx = vy = wz = 0.0
        if pos[2] > 0.8 * self.alt and self.i < len(self.route):
            wx, wy = self.route[self.i]
            dx, dy = wx - pos[0], wy - pos[1]
            d = math.hypot(dx, dy)
            if d < 0.25:
                self.i += 1
            else:
                v = min(self.speed, 0.8 * d)
                head = math.atan2(dy, dx)
                err = wrap_angle(head - yaw)
                if abs(err) > 1.0:  # turn first, mostly on the spot
                    v *= 0.2
                vx, vy = v * dx / d, v * dy / d
                wz = float(np.clip(1.5 * err, -0.6, 0.6))
        elif self.i >= len(self.route):
            self.done.set()
        node.publish(K.CMD_VEL, M.VelocityCommand(M.Header(node.now, 0, "world"), vx, vy, vz, wz))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--map", default="map2_obstacles")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--estimator", default="auto", choices=("auto", "real", "standin"))
    ap.add_argument("--prior-error", type=float, default=0.1, help="stand-in estimator error amplitude, m")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall s")
    ap.add_argument("--keep", default="", help="folder for logs and the final map (default: a temp dir)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override for every service, as quadscout's --set")
    args = ap.parse_args()
    real_est = args.estimator == "real" or (
        args.estimator == "auto" and (REPO / "services/estimator/main.py").exists())
    est = "estimator" if real_est else EST_STANDIN
    tmp = Path(args.keep or tempfile.mkdtemp(prefix="mapper-stack-"))
    tmp.mkdir(parents=True, exist_ok=True)
    with socketlib() as port:
        pass
    ep = f"tcp/127.0.0.1:{port}"
    producers = {K.CMD_VEL: FLY_STANDIN, K.CMD_ARM: FLY_STANDIN}
    if not real_est:
        producers[K.STATE_POSE] = EST_STANDIN
    prod = ", ".join(f"'{k}' = '{v}'" for k, v in producers.items())
    cfg_path = tmp / "stack.toml"
    cfg_path.write_text(
        f"[stack]\nservices = ['sim', 'sensors', '{est}', 'mapper', '{FLY_STANDIN}']\nmap = '{args.map}'\n"
        f"seed = 0\nstart = 0\nrtf = 'max'\nlockstep = true\nproducers = {{ {prod} }}\n"
        f"[zenoh]\nconnect = ['{ep}']\nrouter_listen = ['{ep}']\n"
        f"[mapper]\nsnapshot_dir = '{tmp / 'snap'}'\n")
    cfg = load_config(cfg_path, args.overrides)
    router = zenoh.open(zenoh_config(cfg.zenoh, mode="router", connect=[], listen=[ep]))
    keys = K.Keys(cfg.stack.vehicle)
    listen = zenoh.open(zenoh_config(cfg.zenoh))
    truths = Truths(listen, keys)
    procs = []
    names = ["sim", "sensors", "mapper"] + (["estimator"] if real_est else [])
    for name in names:
        log = open(tmp / f"{name}.log", "w")  # noqa: SIM115
        sets = [a for o in args.overrides for a in ("--set", o)]
        procs.append(subprocess.Popen([sys.executable, "-m", service_module(name), "--config", str(cfg_path), *sets],
                                      cwd=REPO, stdout=subprocess.DEVNULL, stderr=log))
    stop = threading.Event()
    threads = []
    nodes: list[Node] = []
    if not real_est:
        en = Node(EST_STANDIN, cfg)
        nodes.append(en)
        threads.append(threading.Thread(target=standin_estimator, args=(en, stop, args.prior_error), daemon=True))
    fn = Node(FLY_STANDIN, cfg)
    nodes.append(fn)
    flier = Flier(fn, ROUTES[args.map], args.speed)

    def fly() -> None:
        fn.start()
        while not stop.is_set():
            fn.spin_once(0.02)

    threads.append(threading.Thread(target=fly, daemon=True))
    for th in threads:
        th.start()
    wall0 = time.monotonic()
    ok = True
    try:
        while not flier.done.wait(1.0):
            if int(time.monotonic() - wall0) % 30 == 0:
                st = flier.state
                print(f"  wall {time.monotonic() - wall0:.0f} s: waypoint {flier.i}/{len(flier.route)}, "
                      f"at {None if st is None else np.round(st[0], 2)}", flush=True)
            if time.monotonic() - wall0 > args.timeout:
                print(f"timeout: waypoint {flier.i}/{len(flier.route)}")
                ok = False
                break
            if any(p.poll() is not None for p in procs):
                print("a service died:", [(n, p.poll()) for n, p in zip(names, procs, strict=True)])
                ok = False
                break
        wall = time.monotonic() - wall0
        time.sleep(2.0)
        grid = None
        for reply in listen.get(keys.data(K.MAP_GRID), timeout=5.0):
            if reply.ok is not None:
                grid = M.decode(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), str(reply.ok.encoding),
                                M.OccupancyGrid)
    finally:
        stop.set()
        for th in threads:
            th.join(5.0)
        for n in nodes:
            n.close()
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(15.0)
            except subprocess.TimeoutExpired:
                p.kill()
        listen.close()
        router.close()
    report(args, truths, grid, wall, tmp, ok, real_est)
    sys.stdout.flush()
    os._exit(0 if ok else 1)  # zenoh's threads can hold up interpreter exit


class socketlib:  # noqa: N801 (a free port, as a context manager)
    def __enter__(self) -> int:
        import socket

        self.s = socket.socket()
        self.s.bind(("127.0.0.1", 0))
        return self.s.getsockname()[1]

    def __exit__(self, *exc) -> None:
        self.s.close()


def report(args, truths: Truths, grid, wall: float, tmp: Path, ok: bool, real_est: bool) -> None:
    world = load_world(args.map)
    exy, eyaw, missing = [], [], 0
    for p in truths.slam:
        tr = truths.by_stamp.get(round(p.header.stamp, 6))
        if tr is None:
            missing += 1
            continue
        exy.append(math.hypot(p.x - tr[0], p.y - tr[1]))
        eyaw.append(abs(wrap_angle(p.yaw - tr[2])))
    exy, eyaw = np.array(exy), np.degrees(np.array(eyaw))
    tr_t = np.array(sorted(truths.by_stamp))
    np.savez(tmp / "series.npz", slam=np.array([[p.header.stamp, p.x, p.y, p.yaw, p.score] for p in truths.slam]),
             est=np.array(truths.est), truth=np.array([[t, *truths.by_stamp[t]] for t in tr_t]))
    pxy, pyaw = [], []
    for t, x, y, yaw, _ in truths.est:
        tr = truths.by_stamp.get(round(t, 6))
        if tr is not None:
            pxy.append(math.hypot(x - tr[0], y - tr[1]))
            pyaw.append(abs(wrap_angle(yaw - tr[2])))
    pxy, pyaw = np.array(pxy), np.degrees(np.array(pyaw))
    sim_t = max(truths.by_stamp) if truths.by_stamp else 0.0
    print(f"map {args.map}, estimator {'real' if real_est else 'stand-in'}, speed {args.speed} m/s, "
          f"{'completed' if ok else 'NOT completed'}: {sim_t:.1f} s sim in {wall:.1f} s wall; logs in {tmp}; "
          f"{missing} slam/pose without truth", flush=True)
    print("| slam/pose | n | RMSE m | max m | RMSE deg | max deg |")
    print("|---|---|---|---|---|---|")
    if len(exy):
        print(f"| all | {len(exy)} | {np.sqrt(np.mean(exy ** 2)):.4f} | {exy.max():.3f} | "
              f"{np.sqrt(np.mean(eyaw ** 2)):.3f} | {eyaw.max():.2f} |")
    if len(pxy):
        print(f"| state/pose (prior) | {len(pxy)} | {np.sqrt(np.mean(pxy ** 2)):.4f} | {pxy.max():.3f} | "
              f"{np.sqrt(np.mean(pyaw ** 2)):.3f} | {pyaw.max():.2f} |")
    if truths.beat is not None:
        c = truths.beat.counters
        print(f"mapper: scans {c.get('scans')}, matched {c.get('matched')}, updates {c.get('map_updates')}, "
              f"median {c.get('scan_ms_median')} ms/scan, max {c.get('scan_ms_max')} ms, "
              f"dropped_no_pose {c.get('dropped_no_pose')}, dropped_bad {c.get('dropped_bad')}")
    if grid is None:
        print("no map")
        return
    mp = MetricsParams()
    s = world.starts[0]
    truth = TruthGrids.from_world(world, (s.x, s.y), mp)
    spec = grid_spec(grid)
    mfree, mocc = cov.resample_map(spec, grid.data, truth.spec, mp.occupied_threshold, mp.free_threshold,
                                   mp.free_majority)
    iou = cov.map_iou(truth.occupied, truth.reachable, mfree, mocc, mp.iou_tolerance_cells)
    coverage = float((truth.reachable & mfree).sum() / truth.reachable.sum())
    # metrics' IoU drops mapped cells on "hidden" truth cells before crediting the hits; with the truth raster
    # one cell fat where a wall face lies on a cell boundary (map1, map2: every face), that discards the
    # mapper's correct face cells. The same formula crediting every mapped occupied cell, for comparison:
    t_occ = cov.visible_obstacles(truth.occupied, truth.reachable)
    hidden = truth.occupied & ~t_occ
    p_fp = mocc & ~hidden
    r = mp.iou_tolerance_cells
    alt = float((t_occ & cov._dilate(mocc, r)).sum() / (t_occ.sum() + (p_fp & ~cov._dilate(t_occ, r)).sum()))
    print(f"map IoU occupied (±{iou['tolerance_cells']} cell) {iou['occupied']:.3f}, strict "
          f"{iou['occupied_strict']:.3f}, free {iou['free']:.3f}; coverage {coverage:.3f}; occupied IoU crediting "
          f"every mapped occupied cell {alt:.3f}", flush=True)
    from quadscout.common.mapio import save_map_server

    save_map_server(str(tmp / "final_map.pgm"), spec, grid.data)
    os.makedirs(tmp, exist_ok=True)


def grid_spec(msg: M.OccupancyGrid):
    from quadscout.common.grids import GridSpec

    h, w = msg.data.shape
    return GridSpec(msg.origin_x, msg.origin_y, msg.resolution, w, h)


if __name__ == "__main__":
    sys.exit(main())
