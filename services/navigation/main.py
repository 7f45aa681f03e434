"""The navigation service: map/grid, state/pose, sensor/scan, flight/status and mission/status in;
nav/goal, nav/velocity and nav/status out (docs/navigation.md, "Service").

Nothing is planned before the mission says so: the navigator starts when mission/status first reports the
phase "Exploring" (the mission has taken off and put the flight controller in navigation mode), and stops
publishing goals or velocities once the mission has left that phase (time limit, landing).

- target / frontier (map-based): first a look-around — one full turn in place on nav/velocity (LOOK_RATE):
  the LIDAR covers 270°, and the mapper updates its map only after turning or moving (on the ground the
  LIDAR is too low to map anything, so the first airborne map is empty until then). Then `update` on every
  map/grid (2 Hz) and on every change of the flight controller's (goal_id, outcome); a "goal" decision goes
  out on nav/goal.
- wall / opening (reactive): a sim-time timer (`CONTROL_PERIOD`, 20 Hz) steps the follower with the newest
  sensor/scan and state/pose and publishes its request on nav/velocity in header.frame "body" (yaw-only
  body frame: vx forward, vy left, m/s), with `heading` (world yaw, rad) for the 90° turns, else yaw_rate,
  and `altitude` (m). When it ends it publishes one zero velocity (stop now).
- nav/status goes out on change and every STATUS_PERIOD. Every status carries `return_path`: the way from
  the vehicle to home (the first state/pose position) on the navigation grid of the latest map — straight if
  isFlyable, else A* with the clearance relaxed step by step down to the safety radius (target.clearance_levels)
  — replanned at most every HOME_PERIOD, on the newest map, while exploring, once done and all the way home
  (also when the mission's time limit, not the planner, ended exploring).
  The mission flies it when exploring ends (done, or its own time limit); done=True has the reason.

In lockstep navigation comes after the estimator and before flight in stack.services: a velocity computed from
the scan and pose of t is flown by flight at t. map/grid (from the mapper), flight/status and mission/status come
through feedback edges, handled `stack.lockstep_delay` after their stamp.

The navigator never reads sim/*.
"""

from __future__ import annotations

import logging
import math
import pickle

import numpy as np

from quadscout.common import grids, protocol
from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.config import service_state_dir
from quadscout.common.geometry import wrap_angle
from quadscout.common.grids import GridSpec
from quadscout.common.mapio import atomic_write
from quadscout.common.node import Node, run_service, start_control_loop
from quadscout.common.snapshot import load_snapshot
from quadscout.services.navigation import astar, make_navigator, visibility
from quadscout.services.navigation.navgrid import NavGrid, build_navgrid
from quadscout.services.navigation.params import NavigationParams, TargetParams
from quadscout.services.navigation.target import NOT_REACHED, plan_home

log = logging.getLogger("quadscout.navigation")

MAP_BASED = ("target", "frontier", "tour")
CONTROL_PERIOD = 0.05  # s of sim time: the reactive algorithms' control rate (20 Hz)
STATUS_PERIOD = 0.5  # s: nav/status at least this often
LOOK_RATE = 0.6  # rad/s: the look-around turn before the first plan (map-based)
LOOK_TURN = 2.0 * math.pi  # rad turned in place before the first plan
HOME_TOLERANCE = 0.3  # m: closer than this to home, the way home is home itself
HOME_PERIOD = 2.0  # s of sim time between replans of the way home (and at the end)
SNAPSHOT = "navigation.pkl"
SNAPSHOT_VERSION = 1
# the map-derived caches a snapshot leaves out: rebuilt from the next map/grid (latched: at once on a restart)
MAP_CACHES = ("nav", "_passable", "_gain", "params", "p")
# the service's own state a snapshot keeps (beside the planner's)
SERVICE_STATE = ("home", "return_path", "phase", "active", "flight_key", "done", "failed", "reason", "counts",
                 "state", "goal_id", "looking", "look_turned", "look_yaw")


def grid_spec(msg: M.OccupancyGrid) -> GridSpec:
    h, w = msg.data.shape
    return GridSpec(float(msg.origin_x), float(msg.origin_y), float(msg.resolution), int(w), int(h))


def navgrid_of(params: TargetParams, spec: GridSpec, occupancy: np.ndarray) -> NavGrid:
    p = params
    return build_navgrid(spec, occupancy, p.map_resolution, p.occupied_threshold, p.free_threshold,
                         p.min_occupied_cells, p.min_free_fraction)


class NavigationService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: NavigationParams = node.cfg.service("navigation")
        grids.warm_up()  # numba: the map's class counts, compiled (or loaded) before going alive
        visibility.warm_up()  # and the line-of-sight kernels of the map-based planners
        astar.warm_up()  # and A* and Dijkstra (the way home, target's and frontier's selection)
        self.algorithm = self.params.algorithm
        self.map_based = self.algorithm in MAP_BASED
        if self.map_based:
            self.planner = make_navigator(self.algorithm, getattr(self.params, self.algorithm))
            self.grid_params: TargetParams = self.planner.params
        else:
            if self.algorithm == "wall":
                from quadscout.services.navigation.wall import WallFollower

                self.planner = WallFollower(self.params.wall)
            else:
                from quadscout.services.navigation.opening import OpeningExplorer

                self.planner = OpeningExplorer(self.params.opening)
            self.grid_params = self.params.target
        self.pose: tuple[float, float, float, float] | None = None  # x, y, z, yaw
        self.home: tuple[float, float] | None = None
        self.scan: M.LaserScan | None = None
        self.map: tuple[GridSpec, np.ndarray] | None = None
        self.nav: NavGrid | None = None  # navigation grid of self.map, for the way home
        self.return_path: list[tuple[float, float]] = []
        self.return_t = -math.inf
        self.phase = ""
        self.active = False  # the mission is exploring and navigation steers
        self.flight_key: tuple[int, str] | None = None  # last (goal_id, outcome) from flight/status
        self.done = False
        self.failed = False
        self.reason = ""
        self.last_status: tuple | None = None
        self.last_status_t = -math.inf
        self.counts: dict = {}
        self.state = "waiting"
        self.goal_id = 0
        self.looking = self.map_based  # the look-around turn is still to do
        self.look_turned = 0.0
        self.look_yaw: float | None = None
        for name in ("maps", "updates", "goals", "velocities", "home_plans", "no_path_home", "snapshots",
                     "snapshot_errors", "resumed"):
            node.counters[name] = 0
        st = node.cfg.stack
        self.meta = {"algorithm": self.algorithm, "map": str(st.map), "start": int(st.start), "seed": int(st.seed),
                     "vehicle": st.vehicle, "version": SNAPSHOT_VERSION}
        self.snapshot_path = service_state_dir(node.cfg, "navigation") / SNAPSHOT
        self._saved: bytes | None = None

    # --- snapshots: a restarted navigator goes on with its goals and visited set ---------------------------
    def snapshot(self) -> None:
        """Write the planner's state (visited, to visit, dropped, the goal in hand, ids) and the service's (home,
        phase, done, the look-around) to this stack's state folder, atomically, when they changed. The map's
        caches are left out: the next map/grid rebuilds them."""
        planner = {k: v for k, v in vars(self.planner).items() if k not in MAP_CACHES}
        state = {"meta": self.meta, "planner": planner, "service": {k: getattr(self, k) for k in SERVICE_STATE}}
        try:
            blob = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as e:  # a planner attribute that cannot be pickled must not stop navigation
            self.node.counters["snapshot_errors"] += 1
            log.warning("navigation: cannot snapshot the planner: %s", e)
            return
        if blob == self._saved:
            return
        try:
            # no fsync: a killed process loses nothing the kernel has; only a machine crash would, and then the
            # run is over
            atomic_write(self.snapshot_path, lambda fh: fh.write(blob), fsync=False)
        except OSError as e:
            self.node.counters["snapshot_errors"] += 1
            log.warning("navigation: snapshot to %s failed: %s", self.snapshot_path, e)
            return
        self._saved = blob
        self.node.counters["snapshots"] += 1

    def resume_from_stack(self) -> bool:
        """At start-up: go on from this stack's snapshot when this is a restart (the stack holds this service's last
        progress report); a first start deletes a snapshot left in the folder (a run folder used again)."""
        try:
            state = load_snapshot(self.snapshot_path, self.node.is_restart(), self.meta)
            if state is None:
                return False
            for k, v in state["planner"].items():
                setattr(self.planner, k, v)
            for k in SERVICE_STATE:
                setattr(self, k, state["service"][k])
        except Exception as e:  # a damaged snapshot: start afresh, and say so
            log.warning("navigation: cannot resume from %s (%s: %s): starting afresh", self.snapshot_path,
                        type(e).__name__, e)
            return False
        self.node.counters["resumed"] = 1
        self.last_status = None  # say where we are at once
        log.warning("navigation: resumed from %s: %s, %s, goal %d, home %s", self.snapshot_path, self.state,
                    self.counts, self.goal_id, self.home)
        return True

    # --- inputs -------------------------------------------------------------------------------------
    def on_pose(self, msg: M.PoseEstimate) -> None:
        x, y, z = (float(v) for v in msg.position)
        self.pose = (x, y, z, float(msg.yaw))
        if self.home is None:
            self.home = (x, y)

    def on_scan(self, msg: M.LaserScan) -> None:
        self.scan = msg

    def on_map(self, msg: M.OccupancyGrid) -> None:
        self.map = (grid_spec(msg), msg.data)
        self.nav = None
        self.node.counters["maps"] += 1
        if self.active and self.map_based and not self.done and not self.looking:
            self.update(new_map=True, outcome=None, goal_id=None)
            self.nav = self.planner.nav  # the planner's grid of this map serves the way home too
        self.publish_status()

    @property
    def returning(self) -> bool:
        """The mission flies home: the way home must follow the map as it grows, whoever ended exploring."""
        return self.phase == protocol.RETURNING

    def on_mission(self, msg: M.MissionStatus) -> None:
        home = np.asarray(msg.home, float)
        if np.all(np.isfinite(home)):  # the mission's home (where it took off) is the one home of the stack
            self.home = (float(home[0]), float(home[1]))
        was = self.active
        self.phase = msg.phase
        self.active = msg.phase == protocol.EXPLORING and not msg.ended
        if self.active and not was:
            log.info("navigation: mission exploring at t=%.2f: %s starts", self.node.now, self.algorithm)
            # the map-based planner starts with the first map/grid made while exploring: an older one was
            # made on the ground or climbing and may show nothing to explore
        elif was and not self.active:
            log.info("navigation: mission phase %s at t=%.2f: navigation stops steering", msg.phase,
                     self.node.now)
        if self.returning:
            self.return_t = min(self.return_t, self.node.now - HOME_PERIOD)  # a fresh way home when it starts
        if self.active != was:
            self.publish_status(force=True)
            self.snapshot()

    def on_flight(self, msg: M.FlightStatus) -> None:
        key = (int(msg.goal_id), msg.outcome)
        if key == self.flight_key:
            return
        self.flight_key = key
        if self.active and self.map_based and not self.done and not self.looking and msg.outcome \
                and msg.outcome != NOT_REACHED:
            self.update(new_map=False, outcome=msg.outcome, goal_id=int(msg.goal_id))

    # --- map-based planners --------------------------------------------------------------------------
    def update(self, new_map: bool, outcome: str | None, goal_id: int | None) -> None:
        if self.pose is None:
            return
        spec, occ = self.map if (new_map and self.map is not None) else (None, None)
        x, y, _, yaw = self.pose
        d = self.planner.update(spec, occ, (x, y, yaw), outcome, self.node.now, goal_id)
        self.node.counters["updates"] += 1
        st = d.status
        self.state = st.state
        self.counts = {"visited": st.visited, "to_visit": st.to_visit, "dropped": st.dropped}
        if d.action == "goal" and d.goal is not None:
            self.goal_id = d.goal.id
            log.info("navigation: goal %d (%s, %d waypoints, %.1f m) to (%.2f, %.2f) at t=%.2f; %d to visit",
                     d.goal.id, d.goal.mode, len(d.goal.waypoints), d.goal.path_length, *d.goal.destination,
                     self.node.now, st.to_visit)
            self.publish_goal(d.goal.id, d.goal.waypoints)
        elif d.action == "done":
            self.finish(d.reason or st.reason, failed=False)
        self.publish_status()
        self.snapshot()

    # --- reactive followers --------------------------------------------------------------------------
    def look_around(self) -> None:
        """One full turn in place at LOOK_RATE before the first plan; then planning starts with the next map."""
        yaw = self.pose[3]
        if self.look_yaw is not None:
            self.look_turned += abs(float(wrap_angle(yaw - self.look_yaw)))
        self.look_yaw = yaw
        if self.look_turned >= LOOK_TURN:
            self.looking = False
            self.snapshot()
            self.publish_velocity(0.0, 0.0, 0.0, math.nan, math.nan, "body")
            log.info("navigation: looked around (%.0f°) at t=%.2f: planning", math.degrees(self.look_turned),
                     self.node.now)
            return
        self.state = "looking around"
        self.publish_velocity(0.0, 0.0, LOOK_RATE, math.nan, math.nan, "body")

    def on_tick(self, stamp: float) -> None:
        if self.map_based and self.looking and self.active and self.pose is not None:
            self.look_around()
        if not self.map_based and self.active and not self.done and self.pose is not None \
                and self.scan is not None:
            x, y, z, yaw = self.pose
            sc = self.scan
            angles = sc.angles()
            req, st = self.planner.step(stamp, (x, y, yaw), np.asarray(sc.ranges, float), angles,
                                        float(sc.range_min), float(sc.range_max))
            self.state, self.counts = st.state, dict(st.counts)
            if req is None or st.done:
                self.publish_velocity(0.0, 0.0, 0.0, math.nan, math.nan, "body")  # stop now
                self.finish(st.reason or st.state, failed=bool(st.failed))
            else:
                self.publish_velocity(
                    float(req.vx), float(req.vy), float(req.yaw_rate or 0.0),
                    math.nan if req.heading is None else float(req.heading),
                    math.nan if req.altitude is None else float(req.altitude), req.frame)
        self.publish_status()

    # --- the end and the way home --------------------------------------------------------------------
    def finish(self, reason: str, failed: bool) -> None:
        if self.done:
            return
        self.done, self.failed, self.reason = True, failed, reason
        self.state = "failed" if failed else "done"
        self.return_t = -math.inf  # plan the way home from here, now
        log.info("navigation: %s %s at t=%.2f: %s", self.algorithm, self.state, self.node.now, reason)
        self.publish_status(force=True)
        self.snapshot()

    def way_home(self) -> list[tuple[float, float]]:
        """The way home from the current pose (replanned at most every HOME_PERIOD); [] when unknown."""
        now = self.node.now
        if now - self.return_t < HOME_PERIOD or self.pose is None or self.home is None or self.map is None:
            return self.return_path
        self.return_t = now
        if self.nav is None:  # the newest map's grid (the planner's, when it planned on this map)
            self.nav = navgrid_of(self.grid_params, *self.map)
        wps = plan_home(self.grid_params, self.nav, self.pose[:2], self.home, HOME_TOLERANCE)
        self.node.counters["home_plans"] += 1
        if wps is None:
            self.node.counters["no_path_home"] += 1
            wps = []
        self.return_path = wps
        return wps

    # --- outputs -------------------------------------------------------------------------------------
    def publish_goal(self, goal_id: int, waypoints: list[tuple[float, float]]) -> None:
        wps = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
        self.node.publish(K.NAV_GOAL, M.NavGoal(header=self.node.header(), goal_id=int(goal_id), waypoints=wps,
                                                altitude=self.flight_altitude()))
        self.node.counters["goals"] += 1

    def flight_altitude(self) -> float:
        return float(self.node.cfg.vehicle.operating_altitude)

    def publish_velocity(self, vx: float, vy: float, wz: float, heading: float, altitude: float,
                         frame: str) -> None:
        self.node.publish(K.NAV_VELOCITY, M.VelocityCommand(
            header=self.node.header(frame), vx=vx, vy=vy, vz=0.0, yaw_rate=wz, heading=heading,
            altitude=altitude))
        self.node.counters["velocities"] += 1

    def publish_status(self, force: bool = False) -> None:
        c = self.counts
        key = (self.state, self.done, self.reason, self.goal_id, c.get("visited", 0), c.get("to_visit", 0),
               c.get("dropped", 0), self.active)
        now = self.node.now
        if not force and key == self.last_status and now - self.last_status_t < STATUS_PERIOD:
            return
        self.last_status, self.last_status_t = key, now
        path = np.asarray(self.way_home() if (self.active or self.done or self.returning) else [],
                          float).reshape(-1, 2)
        state = self.state if self.active or self.done else f"idle (mission {self.phase or 'not started'})"
        self.node.publish(K.NAV_STATUS, M.NavStatus(
            header=self.node.header(), algorithm=self.algorithm, state=state, done=self.done,
            reason=self.reason, goal_id=int(self.goal_id), visited=int(c.get("visited", 0)),
            to_visit=int(c.get("to_visit", 0)), dropped=int(c.get("dropped", 0)), return_path=path))


def setup(node: Node) -> NavigationService:
    svc = NavigationService(node)
    node.subscribe(K.STATE_POSE, svc.on_pose, queue="latest")
    node.subscribe(K.SENSOR_SCAN, svc.on_scan, queue="latest")
    node.subscribe(K.MAP_GRID, svc.on_map, queue="latest", latched=True)
    node.subscribe(K.MISSION_STATUS, svc.on_mission)
    node.subscribe(K.FLIGHT_STATUS, svc.on_flight)
    return start_control_loop(node, svc, CONTROL_PERIOD)


def main(argv: list[str] | None = None) -> int:
    return run_service("navigation", setup, argv)
