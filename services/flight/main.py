"""The flight service: state/pose, sensor/scan, nav/goal, nav/velocity and mission/command in; cmd/vel,
cmd/arm and flight/status out (docs/flight.md, "Service"). It is the only writer of cmd/vel and cmd/arm.

A control timer (`CONTROL_PERIOD`, 50 Hz of sim time) calls FlightController.step(stamp) and publishes
cmd/vel every tick (header.frame "body": the yaw-only body frame, vx forward, vy left, vz up, m/s, yaw rate
rad/s), cmd/arm on change (and once a second, so a restarted sim gets it), flight/status on change and every
`STATUS_PERIOD`. Flight is last in stack.services, so in lockstep every command is computed from the pose,
scan and goals of its own stamp. A stale pose makes the core hover (zero velocities).

Message → core mapping:
- mission/command: "explore" is the core's "navigate"; "goto" flies to `target` (x, y) at target z (or
  `altitude`); the mission repeats its current command every second, so a command identical to the last one
  received is the same command (the core ignores a seq not newer than the last).
- nav/velocity: vx, vy in header.frame, yaw_rate as is; vz is followed through the altitude loop as the
  setpoint z + vz / Kp_vertical (the core holds an altitude, not a climb rate).
- flight/status: state, goal_id (0 for none), outcome, destination (x, y, z; NaN when none), armed.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from common import keys as K  # noqa: N812 (the runtime's convention)
from common import messages as M  # noqa: N812
from common.node import Node, run_service
from services.flight.controller import FlightController
from services.flight.interface import Goal, MissionCommand, VelocityRequest
from services.flight.params import FlightParams

log = logging.getLogger("quadscout.flight")

CONTROL_PERIOD = 0.02  # s of sim time (50 Hz)
STATUS_PERIOD = 0.2  # s: flight/status at least this often (5 Hz)
ARM_PERIOD = 1.0  # s: cmd/arm repeated this often
KINDS = {"takeoff": "takeoff", "explore": "navigate", "goto": "goto", "hold": "hold", "land": "land"}


class FlightService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: FlightParams = node.cfg.service("flight")
        self.core = FlightController(self.params)
        self.z = 0.0
        self.last_cmd: tuple | None = None
        self.cmd_seq = 0
        self.armed: bool | None = None
        self.arm_t = -math.inf
        self.status_key: tuple | None = None
        self.status_t = -math.inf
        self.state = ""
        for name in ("poses", "scans", "goals", "velocities", "commands", "ticks"):
            node.counters[name] = 0

    def on_pose(self, msg: M.PoseEstimate) -> None:
        x, y, z = (float(v) for v in msg.position)
        self.z = z
        self.core.on_pose(msg.header.stamp, x, y, z, float(msg.yaw))
        self.node.counters["poses"] += 1

    def on_scan(self, msg: M.LaserScan) -> None:
        n = len(msg.ranges)
        angles = msg.angle_min + msg.angle_increment * np.arange(n)
        self.core.on_scan(np.asarray(msg.ranges, float), angles, msg.header.stamp, float(msg.range_min),
                          float(msg.range_max))
        self.node.counters["scans"] += 1

    def on_goal(self, msg: M.NavGoal) -> None:
        wps = tuple((float(x), float(y)) for x, y in np.asarray(msg.waypoints).reshape(-1, 2))
        alt = float(msg.altitude) if math.isfinite(msg.altitude) and msg.altitude > 0 else None
        self.core.on_goal(Goal(wps, int(msg.goal_id), alt))
        self.node.counters["goals"] += 1

    def on_velocity(self, msg: M.VelocityCommand) -> None:
        kp = self.params.vertical.kp
        alt = self.z + msg.vz / kp if kp > 0 else None
        req = VelocityRequest(float(msg.vx), float(msg.vy), msg.header.frame, yaw_rate=float(msg.yaw_rate),
                              altitude=alt)
        self.core.on_velocity(req, msg.header.stamp)
        self.node.counters["velocities"] += 1

    def on_command(self, msg: M.MissionCommand) -> None:
        t = np.asarray(msg.target, float)
        key = (msg.command, tuple(np.round(np.nan_to_num(t, nan=1e9), 6)), round(float(msg.altitude), 6))
        if key == self.last_cmd:
            return  # the mission's periodic repeat of its current command
        self.last_cmd = key
        self.cmd_seq += 1
        kind = KINDS[msg.command]
        waypoints: tuple[tuple[float, float], ...] = ()
        altitude = float(msg.altitude) if math.isfinite(msg.altitude) and msg.altitude > 0 else None
        if kind == "goto":
            if not (math.isfinite(t[0]) and math.isfinite(t[1])):
                raise ValueError("mission/command goto: target x, y must be finite")
            waypoints = ((float(t[0]), float(t[1])),)
            if math.isfinite(t[2]) and t[2] > 0:
                altitude = float(t[2])
        log.info("flight: mission command %s at t=%.2f", msg.command, self.node.now)
        self.core.on_mission_command(MissionCommand(kind, self.cmd_seq, waypoints, altitude))
        self.node.counters["commands"] += 1

    def on_tick(self, stamp: float) -> None:
        cmd, armed, st = self.core.step(stamp)
        node = self.node
        node.counters["ticks"] += 1
        node.publish(K.CMD_VEL, M.VelocityCommand(node.header("body"), cmd.vx, cmd.vy, cmd.vz, cmd.yaw_rate))
        if armed != self.armed or stamp - self.arm_t >= ARM_PERIOD:
            node.publish(K.CMD_ARM, M.ArmCommand(node.header(), bool(armed)))
            self.armed, self.arm_t = armed, stamp
        dest = np.full(3, np.nan) if st.destination is None else np.asarray(st.destination, float)
        gid = int(st.goal_id) if st.goal_id is not None else 0
        key = (st.state, gid, st.outcome, st.armed, tuple(np.round(np.nan_to_num(dest, nan=1e9), 3)))
        if key != self.status_key or stamp - self.status_t >= STATUS_PERIOD - 1e-9:
            if st.state != self.state:
                log.info("flight: %s -> %s at t=%.2f (%s)", self.state or "start", st.state, stamp, st.reason)
                self.state = st.state
            node.publish(K.FLIGHT_STATUS, M.FlightStatus(node.header(), st.state, gid, st.outcome, dest,
                                                         bool(st.armed)))
            self.status_key, self.status_t = key, stamp
            node.counters["speed_limit"] = round(st.speed_limit, 3) if math.isfinite(st.speed_limit) else -1


def setup(node: Node) -> FlightService:
    svc = FlightService(node)
    node.subscribe(K.STATE_POSE, svc.on_pose, queue="latest")
    node.subscribe(K.SENSOR_SCAN, svc.on_scan, queue="latest")
    node.subscribe(K.MISSION_COMMAND, svc.on_command)
    node.subscribe(K.NAV_GOAL, svc.on_goal)
    node.subscribe(K.NAV_VELOCITY, svc.on_velocity)
    node.timer(CONTROL_PERIOD, svc.on_tick)
    return svc


def main(argv: list[str] | None = None) -> int:
    return run_service("flight", setup, argv)
