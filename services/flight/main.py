"""The flight service: state/pose, sensor/scan, sensor/sonar, nav/goal, nav/velocity and mission/command in; cmd/vel,
cmd/arm and flight/status out (docs/flight.md, "Service"). It is the only writer of cmd/vel and cmd/arm.

A control timer (`CONTROL_PERIOD`, 50 Hz of sim time) calls FlightController.step(stamp) and publishes
cmd/vel every tick (header.frame "body": the yaw-only body frame, vx forward, vy left, vz up, m/s, yaw rate
rad/s), cmd/arm on change (and once a second, so a restarted sim gets it), flight/status on change and every
`STATUS_PERIOD`. Flight comes after the estimator and navigation in stack.services, so in lockstep every command
is computed from the pose, scan, goals and velocity requests of its own stamp (mission/command, from the mission
after it, is a feedback edge). A stale pose makes the core hover (zero velocities).

Message → core mapping:
- mission/command: command, seq (the core ignores a seq not newer than the last: the mission's periodic
  repeats), waypoints (goto's path), altitude.
- nav/velocity: vx, vy in header.frame; `heading` (world yaw, rad) when finite, else yaw_rate; `altitude`
  when finite, else vz followed through the altitude loop as the setpoint z + vz / Kp_vertical (the core
  holds an altitude, not a climb rate), else the operating altitude.
- flight/status: state, mode, goal_id (0 for none), mission_seq, outcome, destination (x, y, z; NaN when
  none), position (NaN before a pose), armed, pose_stale.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.node import Node, run_service, start_control_loop
from quadscout.common.protocol import Goal, MissionOrder, VelocityRequest
from quadscout.services.flight.controller import FlightController, Resume
from quadscout.services.flight.params import FlightParams
from quadscout.services.flight.safety import limit_drift

log = logging.getLogger("quadscout.flight")

CONTROL_PERIOD = 0.02  # s of sim time (50 Hz)
STATUS_PERIOD = 0.2  # s: flight/status at least this often (5 Hz)
ARM_PERIOD = 1.0  # s: cmd/arm repeated this often


class FlightService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: FlightParams = node.cfg.service("flight")
        self.core = FlightController(self.params, node.cfg.vehicle.operating_altitude)
        self.z = 0.0
        self.velocity = (0.0, 0.0, 0.0)  # state/pose: world velocity (m/s) and yaw (rad)
        self.scan: tuple[np.ndarray, np.ndarray, float, float, float] | None = None
        self.armed: bool | None = None
        self.last_seq = -1
        self.arm_t = -math.inf
        self.status_key: tuple | None = None
        self.status_t = -math.inf
        self.state = ""
        for name in ("poses", "scans", "sonars", "goals", "velocities", "commands", "commands_rejected", "ticks",
                     "drift_brakes", "resumed"):
            node.counters[name] = 0
        # a restart that found nothing of its earlier run: decide from the first pose (resume_from_pose)
        self.blind_restart = False

    # --- a restart: take over from the stack's state --------------------------------------------------
    def resume_from_stack(self) -> None:
        """If this is a restart, take the vehicle over from the earlier run's last flight/status (retained by the
        supervisor), the mission's last command and the navigator's last goal (latched): airborne stays
        airborne, never a disarm (FlightController.resume)."""
        node = self.node
        status = node.retained(K.FLIGHT_STATUS)
        cmd = node.retained(K.MISSION_COMMAND)
        if status is None:
            self.blind_restart = node.is_restart()
            self._pending_cmd = cmd
            if self.blind_restart:
                log.warning("flight: restarted without a flight/status of the earlier run: taking over from the "
                            "first pose")
            return
        mode, seq = status.mode, int(status.mission_seq)
        path: tuple[tuple[float, float], ...] = ()
        alt = None
        gid = int(status.goal_id) or None
        if cmd is not None and int(cmd.seq) == seq and cmd.command == "goto":
            path, alt, gid = _waypoints(cmd.waypoints), cmd.altitude, None
        elif mode == "navigation" and gid is not None:
            goal = node.retained(K.NAV_GOAL)
            if goal is not None and int(goal.goal_id) == gid:
                path, alt = _waypoints(goal.waypoints), goal.altitude
        prev = Resume(status.state, mode, seq, bool(status.armed), gid, status.outcome, path,
                      float(alt) if alt is not None and math.isfinite(alt) else None)
        self.core.resume(prev)
        self.last_seq = max(self.last_seq, seq)
        node.counters["resumed"] = 1
        log.warning("flight: resumed after a restart from %s (%s mode, armed %s, mission seq %d%s)", status.state,
                    mode, status.armed, seq, f", flying a {len(path)}-waypoint path again" if path else "")
        if cmd is not None and int(cmd.seq) > seq:  # a command the earlier run had not taken yet
            self.on_command(cmd)

    def resume_from_pose(self, z: float) -> None:
        """A restart with no flight/status to go on: airborne (z above the landed altitude) means airborne."""
        self.blind_restart = False
        cmd = getattr(self, "_pending_cmd", None)
        seq = int(cmd.seq) if cmd is not None else 0
        mode = "navigation" if cmd is not None and cmd.command == "navigate" else "mission"
        airborne = z > 2.0 * self.params.landed_altitude + 0.1
        self.core.resume(Resume("Hovering" if airborne else "GroundAtRest", mode, seq, airborne))
        self.last_seq = max(self.last_seq, seq)
        self.node.counters["resumed"] = 1
        log.warning("flight: took over at z = %.2f m: %s", z, "airborne, hovering" if airborne else "on the ground")

    def on_pose(self, msg: M.PoseEstimate) -> None:
        x, y, z = (float(v) for v in msg.position)
        self.z = z
        if self.blind_restart:
            self.resume_from_pose(z)
        self.velocity = (float(msg.velocity[0]), float(msg.velocity[1]), float(msg.yaw))
        self.core.on_pose(msg.header.stamp, x, y, z, float(msg.yaw), float(msg.velocity[2]))
        self.node.counters["poses"] += 1

    def on_scan(self, msg: M.LaserScan) -> None:
        angles = msg.angles()
        r = np.asarray(msg.ranges, float)
        self.scan = (r, angles, msg.header.stamp, float(msg.range_min), float(msg.range_max))
        self.core.on_scan(r, angles, msg.header.stamp, float(msg.range_min), float(msg.range_max))
        self.node.counters["scans"] += 1

    def on_sonar(self, msg: M.Range) -> None:
        self.core.on_sonar(msg.header.stamp, float(msg.range), float(msg.min_range), float(msg.max_range))
        self.node.counters["sonars"] += 1

    def on_goal(self, msg: M.NavGoal) -> None:
        wps = tuple((float(x), float(y)) for x, y in np.asarray(msg.waypoints).reshape(-1, 2))
        alt = float(msg.altitude) if math.isfinite(msg.altitude) and msg.altitude > 0 else None
        self.core.on_goal(Goal(wps, int(msg.goal_id), alt))
        self.node.counters["goals"] += 1

    def on_velocity(self, msg: M.VelocityCommand) -> None:
        kp = self.params.vertical.kp
        if math.isfinite(msg.altitude):
            alt = float(msg.altitude)
        elif msg.vz != 0.0 and kp > 0:
            alt = self.z + msg.vz / kp
        else:
            alt = None
        heading = float(msg.heading) if math.isfinite(msg.heading) else None
        req = VelocityRequest(float(msg.vx), float(msg.vy), msg.header.frame,
                              yaw_rate=None if heading is not None else float(msg.yaw_rate), heading=heading,
                              altitude=alt)
        self.core.on_velocity(req, msg.header.stamp)
        self.node.counters["velocities"] += 1

    def on_command(self, msg: M.MissionCommand) -> None:
        wps = tuple((float(x), float(y)) for x, y in np.asarray(msg.waypoints).reshape(-1, 2))
        altitude = float(msg.altitude) if math.isfinite(msg.altitude) and msg.altitude > 0 else None
        got = self.core.on_mission_command(MissionOrder(msg.command, int(msg.seq), wps, altitude))
        if got == "taken":
            self.last_seq = int(msg.seq)
            log.info("flight: mission command %s (seq %d) at t=%.2f", msg.command, msg.seq, self.node.now)
        elif got == "rejected":
            self.node.counters["commands_rejected"] += 1
            if self.node.counters["commands_rejected"] == 1:
                log.warning("flight: mission command %s with seq %d rejected at t=%.2f: more than %d ahead of the "
                            "last one taken (%d) (further ones only counted)", msg.command, msg.seq, self.node.now,
                            self.params.mission_seq_window, self.last_seq)
        self.node.counters["commands"] += 1

    def on_tick(self, stamp: float) -> None:
        cmd, armed, st = self.core.step(stamp)
        node = self.node
        node.counters["ticks"] += 1
        vx, vy = self.drift_limited(cmd.vx, cmd.vy, stamp)
        node.publish(K.CMD_VEL, M.VelocityCommand(header=node.header("body"), vx=vx, vy=vy, vz=cmd.vz,
                                                   yaw_rate=cmd.yaw_rate))
        if self.blind_restart:
            return  # neither arm nor disarm a vehicle whose state is not known yet (a hover command only)
        if armed != self.armed or stamp - self.arm_t >= ARM_PERIOD:
            node.publish(K.CMD_ARM, M.ArmCommand(header=node.header(), arm=bool(armed)))
            self.armed, self.arm_t = armed, stamp
        dest = np.full(3, np.nan) if st.destination is None else np.asarray(st.destination, float)
        gid = int(st.goal_id) if st.goal_id is not None else 0
        key = (st.state, st.mode, gid, st.mission_seq, st.outcome, st.armed, tuple(np.round(np.nan_to_num(dest, nan=1e9), 3)))
        if key != self.status_key or stamp - self.status_t >= STATUS_PERIOD - 1e-9:
            if st.state != self.state:
                log.info("flight: %s -> %s at t=%.2f (%s)", self.state or "start", st.state, stamp, st.reason)
                self.state = st.state
            pos = np.full(3, np.nan) if st.position is None else np.asarray(st.position, float)
            node.publish(K.FLIGHT_STATUS, M.FlightStatus(
                header=node.header(), state=st.state, mode=st.mode, goal_id=gid, mission_seq=int(st.mission_seq),
                outcome=st.outcome, destination=dest, position=pos, armed=bool(st.armed),
                pose_stale=bool(st.pose_stale)))
            self.status_key, self.status_t = key, stamp
            node.counters["speed_limit"] = round(st.speed_limit, 3) if math.isfinite(st.speed_limit) else -1


    def drift_limited(self, vx: float, vy: float, stamp: float) -> tuple[float, float]:
        """The stopping limit on the actual direction of travel too (safety.limit_drift), with a fresh scan."""
        sc = self.scan
        p = self.params
        if sc is None or stamp - sc[2] > p.scan_timeout:
            return vx, vy
        wvx, wvy, yaw = self.velocity
        c, s = math.cos(yaw), math.sin(yaw)
        bvx, bvy = c * wvx + s * wvy, -s * wvx + c * wvy
        ranges, angles = self.core.scan_with_memory()  # the blind sector's remembered points too
        vx, vy, braking = limit_drift(vx, vy, bvx, bvy, ranges, angles, p.max_deceleration, p.reaction_time,
                                      p.vehicle_radius, p.safety_margin, sc[3], sc[4])
        if braking:
            self.node.counters["drift_brakes"] += 1
        return vx, vy


def _waypoints(a: np.ndarray) -> tuple[tuple[float, float], ...]:
    return tuple((float(x), float(y)) for x, y in np.asarray(a, float).reshape(-1, 2))


def setup(node: Node) -> FlightService:
    svc = FlightService(node)
    node.subscribe(K.STATE_POSE, svc.on_pose, queue="latest")
    node.subscribe(K.SENSOR_SCAN, svc.on_scan, queue="latest")
    node.subscribe(K.SENSOR_SONAR, svc.on_sonar)  # contact evidence for touch-down (20 Hz)
    node.subscribe(K.MISSION_COMMAND, svc.on_command)
    node.subscribe(K.NAV_GOAL, svc.on_goal)
    node.subscribe(K.NAV_VELOCITY, svc.on_velocity)
    return start_control_loop(node, svc, CONTROL_PERIOD)


def main(argv: list[str] | None = None) -> int:
    return run_service("flight", setup, argv)
