"""The mission service: flight/status and nav/status in; mission/command and mission/status out
(docs/mission.md, "Service").

A sim-time timer (`STEP_PERIOD`, 10 Hz) steps the Mission phase machine (services/mission/mission.py):
take off, explore, on nav/status done fly to the start and land; the time limit (MissionParams.time_limit)
ends exploring the same way. Navigation starts steering when mission/status says "Exploring", and stops
when it leaves that phase (services/navigation/main.py).

Message mapping:
- The core's flight status is flight/status as a dict (stamp = header.stamp; position None while NaN).
  The mission does not read state/pose: home is the position flight/status reports before take-off.
- mission/command carries the core's command, seq (repeats every resend_period keep their seq), waypoints
  (goto: the navigation's return_path when it gives one, then home) and altitude.
- mission/status: phase (Idle, TakingOff, Exploring, Returning, Landing, Landed), ended (the core's
  `finished`), success, reason, elapsed (s of sim time since the mission service's first step).
  Published on every change and every STATUS_PERIOD.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.node import Node, run_service, start_control_loop
from quadscout.common.protocol import MissionOrder
from quadscout.services.mission.mission import Mission
from quadscout.services.mission.params import MissionParams

log = logging.getLogger("quadscout.mission")

STEP_PERIOD = 0.1  # s of sim time
STATUS_PERIOD = 0.5  # s: mission/status at least this often


class MissionService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: MissionParams = node.cfg.service("mission")
        self.core = Mission(self.params)
        self.default_altitude = float(node.cfg.vehicle.operating_altitude)
        self.flight: dict | None = None
        self.nav: dict | None = None
        self.last_seq = 0
        self.status_key: tuple | None = None
        self.status_t = -math.inf
        self.phase = ""
        for name in ("commands", "flight_status", "nav_status", "resumed"):
            node.counters[name] = 0

    def resume_from_stack(self) -> None:
        """If this is a restart, go on from the earlier run's last mission/status and mission/command (the
        supervisor retains both): the phase and home come back, not a second take-off from Idle."""
        node = self.node
        status = node.retained(K.MISSION_STATUS)
        if status is None:
            return
        cmd = node.retained(K.MISSION_COMMAND)
        order = None
        if cmd is not None:
            wps = tuple((float(x), float(y)) for x, y in np.asarray(cmd.waypoints, float).reshape(-1, 2))
            alt = float(cmd.altitude) if math.isfinite(cmd.altitude) and cmd.altitude > 0 else None
            order = MissionOrder(cmd.command, int(cmd.seq), wps, alt)
        home = np.asarray(status.home, float)
        self.core.resume({"stamp": status.header.stamp, "phase": status.phase, "reason": status.reason,
                          "elapsed": status.elapsed, "phase_started": status.phase_started,
                          "home": tuple(home) if np.all(np.isfinite(home)) else None}, order)
        self.phase = status.phase
        self.last_seq = order.seq if order is not None else 0
        node.counters["resumed"] = 1
        log.warning("mission: resumed after a restart in phase %s (since t=%.2f), home %s, command %s",
                    status.phase, status.phase_started, self.core.home, f"{cmd.command} #{cmd.seq}" if cmd else "none")

    def on_flight(self, msg: M.FlightStatus) -> None:
        pos = np.asarray(msg.position, float)
        self.flight = {"stamp": msg.header.stamp, "state": msg.state, "mode": msg.mode, "outcome": msg.outcome,
                       "position": tuple(pos) if np.all(np.isfinite(pos)) else None,
                       "pose_stale": bool(msg.pose_stale), "mission_seq": int(msg.mission_seq),
                       "armed": bool(msg.armed), "goal_id": int(msg.goal_id)}
        self.node.counters["flight_status"] += 1

    def on_nav(self, msg: M.NavStatus) -> None:
        path = [(float(x), float(y)) for x, y in np.asarray(msg.return_path, float).reshape(-1, 2)]
        self.nav = {"done": bool(msg.done), "state": msg.state, "reason": msg.reason, "return_path": path,
                    "algorithm": msg.algorithm}
        self.node.counters["nav_status"] += 1

    def on_tick(self, stamp: float) -> None:
        cmd, st = self.core.step(stamp, self.nav, self.flight)
        node = self.node
        if cmd is not None:
            if cmd.seq != self.last_seq:
                self.last_seq = cmd.seq
                log.info("mission: command %s (seq %d) at t=%.2f%s", cmd.kind, cmd.seq, stamp,
                         f" via {len(cmd.waypoints)} waypoints" if cmd.waypoints else "")
            alt = cmd.altitude if cmd.altitude is not None else self.default_altitude
            wps = np.asarray(cmd.waypoints, float).reshape(-1, 2)
            node.publish(K.MISSION_COMMAND, M.MissionCommand(header=node.header(), command=cmd.kind,
                                                             seq=int(cmd.seq), waypoints=wps, altitude=float(alt)),
                         latched=True)
            node.counters["commands"] += 1
        if st.phase != self.phase:
            log.info("mission: phase %s -> %s at t=%.2f%s", self.phase or "start", st.phase, stamp,
                     f" ({st.reason})" if st.reason else "")
            self.phase = st.phase
        key = (st.phase, st.finished, st.success, st.reason)
        if key != self.status_key or stamp - self.status_t >= STATUS_PERIOD - 1e-9:
            home = np.full(2, np.nan) if st.home is None else np.asarray(st.home, float)
            node.publish(K.MISSION_STATUS, M.MissionStatus(
                header=node.header(), phase=st.phase, ended=bool(st.finished), success=bool(st.success),
                reason=st.reason, elapsed=float(st.elapsed), home=home, phase_started=float(st.phase_started)),
                latched=True)
            self.status_key, self.status_t = key, stamp


def setup(node: Node) -> MissionService:
    svc = MissionService(node)
    node.subscribe(K.NAV_STATUS, svc.on_nav)
    node.subscribe(K.FLIGHT_STATUS, svc.on_flight)
    return start_control_loop(node, svc, STEP_PERIOD)


def main(argv: list[str] | None = None) -> int:
    return run_service("mission", setup, argv)
