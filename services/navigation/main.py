"""The navigation service: map/grid, state/pose, sensor/scan, flight/status and mission/status in;
nav/goal, nav/velocity and nav/status out (docs/navigation.md, "Service").

Nothing is planned before the mission says so: the navigator starts when mission/status first reports the
phase "Exploring" (the mission has taken off and put the flight controller in navigation mode), and stops
publishing goals or velocities once the mission has left that phase (time limit, landing).

- target / frontier (map-based): `update` on every map/grid (2 Hz) and on every change of the flight
  controller's (goal_id, outcome); a "goal" decision goes out on nav/goal. When the planner is done it flies
  home first — an A* path on the same navigation grid to the first state/pose position — and only then says
  done=True on nav/status (the mission's own way home is a straight goto, which a wall can block).
- wall / opening (reactive): a sim-time timer (`control_period`, 20 Hz) steps the follower with the newest
  sensor/scan and state/pose and publishes its request on nav/velocity, header.frame "body" (yaw-only body
  frame: vx forward, vy left, m/s). A request's heading (the 90° turns) becomes a yaw rate here, its altitude
  a vertical velocity (P loops below); the flight controller follows vz through its altitude loop. When the
  follower ends it flies home on the map the same way, then says done.

The navigator never reads sim/*.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from common import keys as K  # noqa: N812 (the runtime's convention)
from common import messages as M  # noqa: N812
from common.geometry import wrap_angle
from common.grids import GridSpec
from common.node import Node, run_service
from services.navigation import make_navigator
from services.navigation.astar import astar, turning_points
from services.navigation.navgrid import build_navgrid
from services.navigation.params import NavigationParams, TargetParams
from services.navigation.target import NOT_REACHED, REACHED, is_flyable, nearest_passable

log = logging.getLogger("quadscout.navigation")

EXPLORING = "Exploring"  # the mission phase in which navigation steers
CONTROL_PERIOD = 0.05  # s of sim time: the reactive algorithms' control rate (20 Hz)
STATUS_PERIOD = 0.5  # s: nav/status at least this often
K_HEADING = 1.5  # rad/s per rad: a reactive request's heading -> yaw rate
K_ALTITUDE = 1.0  # m/s per m: a reactive request's altitude -> vertical velocity
MAX_VZ = 0.5  # m/s
HOME_TOLERANCE = 0.5  # m: home reached (the flight controller's own tolerance decides; this is a guard)
HOME_TRIES = 3  # A* / flight attempts to get home before declaring done without it
HOME_TIMEOUT = 240.0  # s of sim time per attempt to fly home


def grid_spec(msg: M.OccupancyGrid) -> GridSpec:
    h, w = msg.data.shape
    return GridSpec(float(msg.origin_x), float(msg.origin_y), float(msg.resolution), int(w), int(h))


def heading_to_yaw_rate(heading: float, yaw: float, limit: float) -> float:
    """P loop on the heading error (rad) -> yaw rate (rad/s, CCW), clamped to ±limit."""
    return float(np.clip(K_HEADING * float(wrap_angle(heading - yaw)), -limit, limit))


def altitude_to_vz(altitude: float, z: float) -> float:
    """P loop on the altitude error (m) -> vertical velocity (m/s), clamped to ±MAX_VZ."""
    return float(np.clip(K_ALTITUDE * (altitude - z), -MAX_VZ, MAX_VZ))


def plan_home(
    params: TargetParams, spec: GridSpec, occupancy: np.ndarray, xy: tuple[float, float],
    home: tuple[float, float],
) -> list[tuple[float, float]] | None:
    """Waypoints (world, m) from xy to home on the navigation grid of `occupancy`: straight if isFlyable,
    else A* with the clearance relaxed step by step down to 0 (narrow doors). None if there is no path."""
    p = params
    nav = build_navgrid(spec, occupancy, p.map_resolution, p.occupied_threshold, p.free_threshold,
                        p.min_occupied_cells, p.min_free_fraction)
    if math.dist(xy, home) < HOME_TOLERANCE:
        return [home]
    for c in range(p.clearance_for_flight, -1, -1):
        passable = nav.passable(c, p.unknown_is_flyable)
        step = min(p.flyable_step, max(c, 0.25) * nav.spec.resolution)
        if is_flyable(nav, xy, home, passable, step):
            return [home]
        start = nearest_passable(passable, nav.cell_of(*xy), p.start_search_radius)
        goal = nearest_passable(passable, nav.cell_of(*home), p.start_search_radius + 2)
        if start is None or goal is None:
            continue
        found = astar(passable, start, goal, p.astar_diagonal)
        if found is None:
            continue
        cells = turning_points(found[0])
        if start != nav.cell_of(*xy):
            cells = [start, *[c_ for c_ in cells if c_ != start]]
        wps = [nav.centre_of(*c_) for c_ in cells] or [home]
        wps[-1] = home
        return wps
    return None


class NavigationService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: NavigationParams = node.cfg.service("navigation")
        self.algorithm = self.params.algorithm
        self.map_based = self.algorithm in ("target", "frontier")
        if self.map_based:
            self.planner = make_navigator(self.algorithm, getattr(self.params, self.algorithm))
            self.grid_params: TargetParams = self.planner.params
        else:
            if self.algorithm == "wall":
                from services.navigation.wall import WallFollower

                self.planner = WallFollower(self.params.wall)
            else:
                from services.navigation.opening import OpeningExplorer

                self.planner = OpeningExplorer(self.params.opening)
            self.grid_params = self.params.target
        self.pose: tuple[float, float, float, float] | None = None  # x, y, z, yaw
        self.home: tuple[float, float] | None = None
        self.scan: M.LaserScan | None = None
        self.map: tuple[GridSpec, np.ndarray] | None = None
        self.phase = ""
        self.active = False  # the mission is exploring and navigation steers
        self.flight_key: tuple[int, str] | None = None  # last (goal_id, outcome) from flight/status
        # the end: "exploring" -> "returning" (flying home) -> "done"
        self.stage = "exploring"
        self.end_reason = ""
        self.failed = False
        self.home_goal_id = 0
        self.home_tries = 0
        self.home_deadline = math.inf
        self.next_goal_id = 1_000_000  # ids of the way home: never clash with the planner's
        self.last_status: tuple | None = None
        self.last_status_t = -math.inf
        self.counts: dict = {}
        self.state = "waiting"
        self.goal_id = 0
        for name in ("maps", "updates", "goals", "velocities", "home_plans", "home_failed"):
            node.counters[name] = 0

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
        self.node.counters["maps"] += 1
        if self.active and self.map_based and self.stage == "exploring":
            self.update(new_map=True, outcome=None, goal_id=None)

    def on_mission(self, msg: M.MissionStatus) -> None:
        was = self.active
        self.phase = msg.phase
        self.active = msg.phase == EXPLORING and not msg.ended
        if self.active and not was:
            log.info("navigation: mission exploring at t=%.2f: %s starts", self.node.now, self.algorithm)
            if self.map_based and self.stage == "exploring":
                self.update(new_map=self.map is not None, outcome=None, goal_id=None)
        elif was and not self.active:
            log.info("navigation: mission phase %s at t=%.2f: navigation stops steering", msg.phase,
                     self.node.now)
        self.publish_status(force=self.active != was)

    def on_flight(self, msg: M.FlightStatus) -> None:
        key = (int(msg.goal_id), msg.outcome)
        if key == self.flight_key:
            return
        self.flight_key = key
        if not self.active:
            return
        if self.stage == "returning":
            if msg.goal_id == self.home_goal_id and msg.outcome == REACHED:
                self.finish("home reached")
            return
        if self.map_based and self.stage == "exploring" and msg.outcome and msg.outcome != NOT_REACHED:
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
        self.state, self.counts = st.state, {"visited": st.visited, "to_visit": st.to_visit,
                                             "dropped": st.dropped}
        if d.action == "goal" and d.goal is not None:
            self.goal_id = d.goal.id
            self.publish_goal(d.goal.id, d.goal.waypoints, self.grid_altitude())
        elif d.action == "done":
            self.start_home(d.reason or st.reason)
        self.publish_status()

    def grid_altitude(self) -> float:
        return float("nan")  # the flight controller's operating altitude

    # --- reactive followers --------------------------------------------------------------------------
    def on_tick(self, stamp: float) -> None:
        if self.stage == "returning" and self.active and stamp > self.home_deadline:
            self.node.counters["home_failed"] += 1
            self.try_home("the way home timed out")
        if self.map_based or not self.active or self.stage != "exploring":
            self.publish_status()
            return
        if self.pose is None or self.scan is None:
            self.publish_status()
            return
        x, y, z, yaw = self.pose
        sc = self.scan
        angles = sc.angle_min + sc.angle_increment * np.arange(len(sc.ranges))
        req, st = self.planner.step(stamp, (x, y, yaw), np.asarray(sc.ranges, float), angles,
                                    float(sc.range_min), float(sc.range_max))
        self.state, self.counts = st.state, dict(st.counts)
        if req is None or st.done:
            self.failed = bool(st.failed)
            self.publish_velocity(0.0, 0.0, 0.0, 0.0, "body")  # stop at once; the way home follows
            self.start_home(st.reason or st.state)
        else:
            limit = getattr(self.planner.p, "turn_rate", 0.6)
            if req.yaw_rate is not None:
                wz = float(req.yaw_rate)
            elif req.heading is not None:
                wz = heading_to_yaw_rate(float(req.heading), yaw, limit)
            else:
                wz = 0.0
            vz = altitude_to_vz(float(req.altitude), z) if req.altitude is not None else 0.0
            self.publish_velocity(float(req.vx), float(req.vy), vz, wz, req.frame)
        self.publish_status()

    # --- the way home and the end --------------------------------------------------------------------
    def start_home(self, reason: str) -> None:
        if self.stage != "exploring":
            return
        self.end_reason = reason
        self.stage = "returning"
        log.info("navigation: %s ended at t=%.2f (%s): flying home", self.algorithm, self.node.now, reason)
        self.try_home("")

    def try_home(self, why: str) -> None:
        if self.home_tries >= HOME_TRIES or self.pose is None or self.home is None or self.map is None:
            self.finish(f"home not reached ({why or 'no map or pose'})")
            return
        self.home_tries += 1
        x, y, _, _ = self.pose
        wps = plan_home(self.grid_params, *self.map, (x, y), self.home)
        self.node.counters["home_plans"] += 1
        if wps is None:
            self.finish("no path home on the map")
            return
        self.next_goal_id += 1
        self.home_goal_id = self.next_goal_id
        self.goal_id = self.home_goal_id
        length = sum(math.dist(a, b) for a, b in zip([(x, y), *wps[:-1]], wps, strict=True))
        self.home_deadline = self.node.now + HOME_TIMEOUT + length / 0.1
        self.state = "returning"
        self.publish_goal(self.home_goal_id, wps, self.grid_altitude())

    def finish(self, how: str) -> None:
        if self.stage == "done":
            return
        self.stage = "done"
        self.state = "failed" if self.failed else "done"
        self.end_reason = f"{self.end_reason}; {how}" if self.end_reason else how
        log.info("navigation: done at t=%.2f: %s", self.node.now, self.end_reason)
        self.publish_status(force=True)

    # --- outputs -------------------------------------------------------------------------------------
    def publish_goal(self, goal_id: int, waypoints: list[tuple[float, float]], altitude: float) -> None:
        wps = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
        alt = altitude if math.isfinite(altitude) else self.flight_altitude()
        self.node.publish(K.NAV_GOAL, M.NavGoal(self.node.header(), int(goal_id), wps, float(alt)))
        self.node.counters["goals"] += 1

    def flight_altitude(self) -> float:
        try:
            return float(self.node.cfg.service("flight").operating_altitude)
        except (KeyError, AttributeError, TypeError):
            return float(self.pose[2]) if self.pose else 0.5

    def publish_velocity(self, vx: float, vy: float, vz: float, wz: float, frame: str) -> None:
        self.node.publish(K.NAV_VELOCITY, M.VelocityCommand(self.node.header(frame), vx, vy, vz, wz))
        self.node.counters["velocities"] += 1

    def publish_status(self, force: bool = False) -> None:
        done = self.stage == "done"
        c = self.counts
        key = (self.state, done, self.end_reason if done else "", self.goal_id, c.get("visited", 0),
               c.get("to_visit", 0), c.get("dropped", 0), self.active)
        now = self.node.now
        if not force and key == self.last_status and now - self.last_status_t < STATUS_PERIOD:
            return
        self.last_status, self.last_status_t = key, now
        state = self.state if self.active or done else f"{self.state} (mission {self.phase or 'not started'})"
        self.node.publish(K.NAV_STATUS, M.NavStatus(
            self.node.header(), self.algorithm, state, done, self.end_reason if done else "",
            int(self.goal_id), int(c.get("visited", 0)), int(c.get("to_visit", 0)), int(c.get("dropped", 0))))


def setup(node: Node) -> NavigationService:
    svc = NavigationService(node)
    node.subscribe(K.STATE_POSE, svc.on_pose, queue="latest")
    node.subscribe(K.SENSOR_SCAN, svc.on_scan, queue="latest")
    node.subscribe(K.MAP_GRID, svc.on_map, queue="latest", latched=True)
    node.subscribe(K.MISSION_STATUS, svc.on_mission)
    node.subscribe(K.FLIGHT_STATUS, svc.on_flight)
    node.timer(CONTROL_PERIOD, svc.on_tick)
    return svc


def main(argv: list[str] | None = None) -> int:
    return run_service("navigation", setup, argv)
