"""The mission service: flight/status, nav/status and state/pose in; mission/command and mission/status out
(docs/mission.md, "Service").

A sim-time timer (`STEP_PERIOD`, 10 Hz) steps the Mission phase machine (services/mission/mission.py):
take off, explore, on nav/status done fly to the start and land; the time limit (MissionParams.time_limit)
ends exploring the same way. Navigation starts steering when mission/status says "Exploring", and stops
when it leaves that phase (services/navigation/main.py).

Message mapping:
- The core's flight status is assembled from flight/status (state, outcome) and state/pose (position, and
  pose_stale when the newest pose is older than POSE_STALE). flight/status does not echo the mission's
  command seq, so `mission_seq` is derived from stamps: flight comes after mission in stack.services, so in
  lockstep a flight/status stamped s was computed after every command stamped <= s (a message is handled
  before a timer of the same stamp); its mission_seq is the newest seq published at or before s.
- The core's "navigate" is mission/command "explore"; a goto sends its last waypoint as `target` (x, y, z).
  The core repeats its current command every resend_period (the flight service drops identical repeats).
- mission/status: phase (Idle, TakingOff, Exploring, Returning, Landing, Landed), ended (the core's
  `finished`), success, reason, elapsed (s of sim time since the mission service's first step).
  Published on every change and every STATUS_PERIOD.
"""

from __future__ import annotations

import bisect
import logging
import math

import numpy as np

from common import keys as K  # noqa: N812 (the runtime's convention)
from common import messages as M  # noqa: N812
from common.node import Node, run_service
from services.mission.mission import Mission
from services.mission.params import MissionParams

log = logging.getLogger("quadscout.mission")

STEP_PERIOD = 0.1  # s of sim time
STATUS_PERIOD = 0.5  # s: mission/status at least this often
POSE_STALE = 0.5  # s: an older state/pose counts as stale
COMMANDS = {"takeoff": "takeoff", "navigate": "explore", "goto": "goto", "hold": "hold", "land": "land"}


class MissionService:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.params: MissionParams = node.cfg.service("mission")
        self.core = Mission(self.params)
        try:
            self.default_altitude = float(node.cfg.service("flight").operating_altitude)
        except (KeyError, AttributeError, TypeError):
            self.default_altitude = 0.5
        self.pose: tuple[float, float, float, float] | None = None  # stamp, x, y, z
        self.flight: M.FlightStatus | None = None
        self.nav: M.NavStatus | None = None
        self.sent_stamps: list[float] = []  # publish stamp of each seq (index = seq - 1)
        self.sent_seqs: list[int] = []
        self.status_key: tuple | None = None
        self.status_t = -math.inf
        self.phase = ""
        for name in ("commands", "flight_status", "nav_status"):
            node.counters[name] = 0

    def on_pose(self, msg: M.PoseEstimate) -> None:
        x, y, z = (float(v) for v in msg.position)
        self.pose = (msg.header.stamp, x, y, z)

    def on_flight(self, msg: M.FlightStatus) -> None:
        self.flight = msg
        self.node.counters["flight_status"] += 1

    def on_nav(self, msg: M.NavStatus) -> None:
        self.nav = msg
        self.node.counters["nav_status"] += 1

    def flight_view(self, stamp: float) -> dict | None:
        """The core's flight status (a dict) from flight/status and state/pose; None before any."""
        f = self.flight
        if f is None:
            return None
        s = f.header.stamp
        i = bisect.bisect_right(self.sent_stamps, s)
        seq = self.sent_seqs[i - 1] if i > 0 else -1
        pos = None if self.pose is None else self.pose[1:4]
        stale = self.pose is None or stamp - self.pose[0] > POSE_STALE
        return {"stamp": s, "state": f.state, "outcome": f.outcome, "position": pos, "pose_stale": stale,
                "mission_seq": seq, "armed": f.armed}

    def on_tick(self, stamp: float) -> None:
        cmd, st = self.core.step(stamp, self.nav, self.flight_view(stamp))
        node = self.node
        if cmd is not None:
            if not self.sent_seqs or cmd.seq != self.sent_seqs[-1]:
                self.sent_stamps.append(stamp)
                self.sent_seqs.append(cmd.seq)
                log.info("mission: command %s (seq %d) at t=%.2f", cmd.kind, cmd.seq, stamp)
            alt = cmd.altitude if cmd.altitude is not None else self.default_altitude
            target = np.full(3, np.nan)
            if cmd.waypoints:
                x, y = cmd.waypoints[-1]
                target = np.array([x, y, alt], float)
            node.publish(K.MISSION_COMMAND, M.MissionCommand(node.header(), COMMANDS[cmd.kind], target,
                                                             float(alt)))
            node.counters["commands"] += 1
        if st.phase != self.phase:
            log.info("mission: phase %s -> %s at t=%.2f%s", self.phase or "start", st.phase, stamp,
                     f" ({st.reason})" if st.reason else "")
            self.phase = st.phase
        key = (st.phase, st.finished, st.success, st.reason)
        if key != self.status_key or stamp - self.status_t >= STATUS_PERIOD - 1e-9:
            node.publish(K.MISSION_STATUS, M.MissionStatus(node.header(), st.phase, bool(st.finished),
                                                           bool(st.success), st.reason, float(st.elapsed)))
            self.status_key, self.status_t = key, stamp


def setup(node: Node) -> MissionService:
    svc = MissionService(node)
    node.subscribe(K.STATE_POSE, svc.on_pose, queue="latest")
    node.subscribe(K.NAV_STATUS, svc.on_nav)
    node.subscribe(K.FLIGHT_STATUS, svc.on_flight)
    node.timer(STEP_PERIOD, svc.on_tick)
    return svc


def main(argv: list[str] | None = None) -> int:
    return run_service("mission", setup, argv)
