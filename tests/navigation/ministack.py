"""A whole mission in one process, for the planner tests and benchmarks: the real navigation, flight and
mission services (their `setup(node)`, unchanged) on an in-process bus, flying a point-mass vehicle in a world
file, with a ray-cast LIDAR and the mapper's own occupancy grid fed the true pose. The real metrics
accumulator measures it (the same report.json fields as a whole-stack run).

What it leaves out is the estimator and the scan matcher (the pose is the truth) and the rigid-body sim
(a point mass, tests/flight/pointmass.py); what it keeps is every decision the planners, the flight
controller and the mission make, with the stack's lockstep delays (a message from a service later in
`stack.services` is handled `lockstep_delay` after its stamp). A map2 mission flies in well under a minute.

    from tests.navigation.ministack import fly
    result = fly("map1", "target", start=0)
    result.report["d_explore"], result.report["coverage"]["final"], result.report["min_clearance_m"]

Ground truth is read here (the world's solids) as the sim and the sensors would: nothing it feeds the
planners comes from anywhere but the LIDAR and the pose.
"""

from __future__ import annotations

import heapq
import logging
import math
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.config import load_config
from quadscout.common.node import edge_delay
from quadscout.common.world import load_world
from quadscout.services.flight import main as flight_main
from quadscout.services.mapper.grid import MultiResGrid
from quadscout.services.mapper.params import MapperParams
from quadscout.services.metrics.accumulator import MetricsAccumulator, TruthGrids
from quadscout.services.metrics.params import MetricsParams
from quadscout.services.mission import main as mission_main
from quadscout.services.navigation import main as navigation_main
from quadscout.services.sensors.raycast import Raycaster

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "flight"))
from pointmass import SONAR_MAX, SONAR_MIN, PointMass, sonar_range  # noqa: E402

TICK = 0.01  # s: the scheduler's step; every period below is a whole number of ticks
SIM_EVERY = 2  # point mass, truth and state/pose at 50 Hz
SCAN_EVERY = 3  # sensor/scan at 33 Hz (the Hokuyo's 40 Hz is not needed for planning)
SONAR_EVERY = 5  # sensor/sonar at 20 Hz (the flight's touch-down and clearance over furniture)
MAP_EVERY = 50  # map/grid every 0.5 s (the mapper's map_period)
N_BEAMS = 1081
ANGLE_MIN = math.radians(-135.0)
ANGLE_INC = math.radians(0.25)
RANGE_MAX = 30.0
CONTACT = 0.3  # m: the vehicle's radius; a truth clearance below it is a contact


class _Bus:
    """Messages between the fake nodes, each handled at stamp + the lockstep delay of its edge."""

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.subs: dict[str, list[tuple[str, Any]]] = defaultdict(list)
        self.queue: list[tuple[float, int, int, Any, Any]] = []
        self.seq = 0
        self.order = {s: i for i, s in enumerate(cfg.stack.services)}
        self.published: dict[str, Any] = {}  # newest message per topic (for the harness to read)

    def publish(self, producer: str, topic: str, msg: Any, stamp: float) -> None:
        self.published[topic] = msg
        for consumer, handler in self.subs[topic]:
            due = stamp + edge_delay(self.cfg.stack, consumer, producer)
            self.seq += 1
            heapq.heappush(self.queue, (round(due, 9), self.order.get(consumer, 99), self.seq, handler, msg))

    def deliver(self, now: float, service: str, nodes: dict[str, _Node]) -> None:
        """Handle every message due by `now` for `service` (in order of stamp, then of publication)."""
        rank = self.order.get(service, 99)
        keep = []
        while self.queue and self.queue[0][0] <= now + 1e-9:
            item = heapq.heappop(self.queue)
            if item[1] != rank:
                keep.append(item)
                continue
            nodes[service].now = now
            item[3](item[4])
        for item in keep:
            heapq.heappush(self.queue, item)


class _Node:
    """What a service's setup() and handlers use of common.node.Node."""

    def __init__(self, service: str, cfg, bus: _Bus) -> None:
        self.service, self.cfg, self.bus = service, cfg, bus
        self.counters: dict[str, Any] = defaultdict(int)
        self.now = 0.0
        self.timers: list[tuple[int, Any]] = []

    def subscribe(self, topic: str, handler, *, queue: str = "fifo", latched: bool = False) -> None:
        self.bus.subs[topic].append((self.service, handler))

    def timer(self, period: float, handler) -> None:
        self.timers.append((max(1, int(round(period / TICK))), handler))

    def publish(self, topic: str, msg: Any, *, latched: bool = False) -> None:
        self.bus.publish(self.service, topic, msg, self.now)

    def header(self, frame: str = "world", stamp: float | None = None) -> M.Header:
        return M.Header(self.now if stamp is None else stamp, 0, frame)

    def retained(self, topic: str, timeout: float = 2.0) -> Any | None:
        return None  # a mini stack is always a first start: nothing to take over

    def is_restart(self) -> bool:
        return False


@dataclass
class Result:
    report: dict  # MetricsAccumulator.report(): d, t, d95, t95, d_explore, t_explore, coverage, ...
    reason: str  # the mission's reason
    success: bool
    phase: str
    nav_counters: dict
    wall_s: float
    planner_ms: list[float] = field(default_factory=list)  # CPU ms (thread time) of each navigation slot
    planner_wall_ms: list[float] = field(default_factory=list)  # the same in wall ms (load-dependent)
    trajectory: np.ndarray | None = None  # (N, 3): t, x, y (truth, whole run)
    goals: list[tuple[float, list]] = field(default_factory=list)  # (stamp, waypoints) of every nav/goal
    contacts: int = 0
    navigation: Any = None  # the NavigationService at the end (its planner, counters, return path)

    def summary(self) -> str:
        r = self.report
        cov = (r.get("coverage") or {}).get("final")
        ex = r.get("exploration") or {}

        def f(v, nd=1):
            return "—" if v is None else f"{v:.{nd}f}"

        return (f"d_explore {f(r.get('d_explore'))} m  t_explore {f(r.get('t_explore'))} s  d95 {f(r.get('d95'))} m"
                f"  d {f(r.get('d'))} m  t {f(r.get('t'))} s  coverage {f(100 * cov if cov is not None else None)} %"
                f"  tail {f(ex.get('tail_fraction'), 3)}  clearance {f(r.get('min_clearance_m'), 2)} m"
                f"  contacts {self.contacts}  success {self.success}  ({self.reason})")


def fly(world_name: str, algorithm: str, start: int = 0, overrides: list[str] | tuple[str, ...] = (),
        t_max: float = 1900.0, seed: int = 0, log: bool = False) -> Result:
    """Fly one mission of `algorithm` in `world_name` from start pose `start`; the default config with
    `overrides` (`--set` syntax). Ends when the mission has landed (or at t_max s of sim time)."""
    if log:
        logging.basicConfig(level=logging.INFO, format="%(message)s")
    state_dir = tempfile.mkdtemp(prefix="quadscout-ministack-")  # the snapshots: never another stack's folder
    ov = [f'stack.map="{world_name}"', f"stack.start={start}", f"stack.seed={seed}",
          f'navigation.algorithm="{algorithm}"', f'stack.state_dir="{state_dir}"', *overrides]
    cfg = load_config(None, ov)
    world = load_world(world_name)
    sp = world.starts[start]
    bus = _Bus(cfg)
    nodes = {name: _Node(name, cfg, bus) for name in ("navigation", "flight", "mission")}
    nav_svc = navigation_main.setup(nodes["navigation"])
    flight_main.setup(nodes["flight"])
    mission_main.setup(nodes["mission"])
    mp: MapperParams = cfg.service("mapper")
    metrics_params: MetricsParams = cfg.service("metrics")
    truth = TruthGrids.from_world(world, (sp.x, sp.y), metrics_params)
    acc = MetricsAccumulator(truth, metrics_params)
    rc = Raycaster(world)
    xmin, ymin, xmax, ymax = world.bounds
    grid = MultiResGrid(mp.resolution, 1, max(xmax - xmin, ymax - ymin) + 4.0,
                        ((xmin + xmax) / 2, (ymin + ymax) / 2), mp.p_occupied, mp.p_free, mp.log_odds_clamp)
    grid.ensure(xmin, ymin, xmax, ymax, margin=2.0)
    lidar_dz = float(cfg.vehicle.lidar_mount[2])
    veh = PointMass(x=sp.x, y=sp.y, z=0.0, yaw=sp.yaw)
    cmd = M.VelocityCommand()
    armed = False

    def on_cmd(msg: M.VelocityCommand) -> None:
        nonlocal cmd
        cmd = msg

    def on_arm(msg: M.ArmCommand) -> None:
        nonlocal armed
        armed = bool(msg.arm)

    nodes["sim"] = _Node("sim", cfg, bus)
    nodes["sim"].subscribe(K.CMD_VEL, on_cmd)
    nodes["sim"].subscribe(K.CMD_ARM, on_arm)
    goals: list[tuple[float, list]] = []
    nodes["sim"].subscribe(K.NAV_GOAL, lambda m: goals.append((nodes["sim"].now, np.asarray(m.waypoints).tolist())))
    mission_state: dict = {}

    def on_mission(msg: M.MissionStatus) -> None:
        mission_state.update(phase=msg.phase, ended=msg.ended, success=msg.success, reason=msg.reason)
        acc.on_mission_status(msg.header.stamp, msg.phase, msg.reason or None, msg.success if msg.ended else None)

    nodes["metrics"] = _Node("metrics", cfg, bus)
    nodes["metrics"].subscribe(K.MISSION_STATUS, on_mission)

    beam = ANGLE_MIN + ANGLE_INC * np.arange(N_BEAMS)
    last_update: tuple[float, float, float] | None = None
    planner_ms: list[float] = []
    planner_wall: list[float] = []
    traj: list[tuple[float, float, float]] = []
    contacts, in_contact = 0, False
    _, dist_field = world.distance_field(metrics_params.coverage_resolution, z=metrics_params.truth_z)
    dspec, _ = world.occupancy(metrics_params.coverage_resolution, z=metrics_params.truth_z)
    wall0 = time.monotonic()
    tick = 0
    order = [s for s in cfg.stack.services if s in nodes]
    while True:
        now = round(tick * TICK, 9)
        if now > t_max or mission_state.get("ended"):
            break
        for name in order:
            node = nodes[name]
            node.now = now
            t0, c0 = time.perf_counter(), time.thread_time()
            bus.deliver(now, name, nodes)
            if name == "sim" and tick % SIM_EVERY == 0:
                if tick > 0:
                    veh.step(cmd, armed, SIM_EVERY * TICK)
                x, y, z = (float(v) for v in veh.pos)
                acc.on_truth(now, (x, y, z), veh.yaw)
                traj.append((now, x, y))
                ix, iy = dspec.world_to_cell(x, y)
                clear = float(dist_field[int(iy), int(ix)]) if dspec.contains(ix, iy) else math.inf
                if z > 0.2 and clear < CONTACT and not in_contact:
                    contacts += 1
                in_contact = z > 0.2 and clear < CONTACT
                node.publish(K.STATE_POSE, M.PoseEstimate(header=node.header(), position=np.array([x, y, z]),
                                                          velocity=veh.vel.copy(), yaw=float(veh.yaw)))
            if name == "sim" and tick % SONAR_EVERY == 0:
                x, y, z = (float(v) for v in veh.pos)
                # the sonar 5 cm over the point mass's z (z = 0: standing on the floor); the first surface
                # below it, the floor when the cast finds none
                below = float(rc.cast(np.array([x, y, z + 0.05]), np.array([[0.0, 0.0, -1.0]]), SONAR_MAX)[0])
                ground = z + 0.05 - below if math.isfinite(below) and below < z + 0.05 else 0.0
                node.publish(K.SENSOR_SONAR, M.Range(header=node.header("sonar"), range=sonar_range(z, ground),
                                                     min_range=SONAR_MIN, max_range=SONAR_MAX, field_of_view=0.0))
            if name == "sim" and tick % SCAN_EVERY == 0:
                x, y, z = (float(v) for v in veh.pos)
                zl = z + lidar_dz
                dirs = np.column_stack([np.cos(beam + veh.yaw), np.sin(beam + veh.yaw), np.zeros(N_BEAMS)])
                r = rc.cast(np.array([x, y, zl]), dirs, RANGE_MAX)
                hit = np.isfinite(r)
                ranges = np.where(hit, r, RANGE_MAX).astype(np.float32)
                node.publish(K.SENSOR_SCAN, M.LaserScan(header=node.header("laser"), angle_min=ANGLE_MIN,
                                                        angle_increment=ANGLE_INC, range_min=0.1,
                                                        range_max=RANGE_MAX, ranges=ranges))
                # the mapper: hits only, after moving update_distance or turning update_angle, in the air
                moved = last_update is None or math.hypot(x - last_update[0], y - last_update[1]) >= \
                    mp.update_distance or abs(math.remainder(veh.yaw - last_update[2], 2 * math.pi)) >= mp.update_angle
                if zl > mp.floor_margin and moved and hit.any():
                    grid.update((x, y), x + r[hit] * np.cos(beam[hit] + veh.yaw),
                                y + r[hit] * np.sin(beam[hit] + veh.yaw))
                    last_update = (x, y, veh.yaw)
            if name == "sim" and tick % MAP_EVERY == 0 and last_update is not None:
                spec, occ = grid.occupancy(0)
                node.publish(K.MAP_GRID, M.OccupancyGrid(header=node.header("map"), resolution=spec.resolution,
                                                         origin_x=spec.origin_x, origin_y=spec.origin_y, data=occ))
                acc.on_map(spec, occ, now)
            for period, handler in node.timers:
                if tick % period == 0:
                    handler(now)
            if name == "navigation":
                planner_ms.append((time.thread_time() - c0) * 1e3)
                planner_wall.append((time.perf_counter() - t0) * 1e3)
        tick += 1
    report = acc.report()
    shutil.rmtree(state_dir, ignore_errors=True)
    return Result(report, mission_state.get("reason", ""), bool(mission_state.get("success")),
                  mission_state.get("phase", ""), dict(nodes["navigation"].counters), time.monotonic() - wall0,
                  planner_ms, planner_wall, np.asarray(traj), goals, contacts, nav_svc)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="fly one mission in the in-process mini stack")
    ap.add_argument("world")
    ap.add_argument("algorithm")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--log", action="store_true")
    a = ap.parse_args()
    res = fly(a.world, a.algorithm, a.start, a.overrides, log=a.log)
    print(f"{a.world} {a.algorithm} s{a.start}: {res.summary()}  [{res.wall_s:.0f} s wall, "
          f"navigation's loop: max {max(res.planner_ms):.0f} ms CPU per step]")
