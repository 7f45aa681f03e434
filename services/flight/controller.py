"""The flight controller: thesis Algorithms 2-3 as a state machine, PID per section 3.5.

States (common/protocol.py):

    GroundAtRest --takeoff--> AscendingToFlightAltitude --|z - z_op| < tol--> Hovering
    Hovering --new destination--> CorrectingHeading                    (publish DestinationNotReached)
    CorrectingHeading --|heading error| < tol--> FlyingToDestination
    FlyingToDestination --within position_tolerance of the last waypoint--> Hovering (DestinationReached)
    FlyingToDestination --|heading error| > heading_recorrect--> CorrectingHeading
    Hovering --fresh velocity request (navigation mode)--> FollowingVelocity --request lapses--> Hovering
    any airborne state --land--> Landing --contact--> Landed (disarmed)
    airborne, contact while a climb is commanded (crash_time) --> Landed (disarmed: on the ground unexpectedly)
    Landed --takeoff--> AscendingToFlightAltitude

Contact (touch-down) needs evidence of it, never the estimated height alone: the sonar at its minimum range and
the pose's vertical speed below touchdown_speed, both for touchdown_time, while a descent is commanded (so the
autopilot's thrust has wound down below hover). The motors are never cut on the estimate's word.

PID (eqs. 3.51-3.53): v_x,d from the position error in the heading direction (the distance left along the
path, projected on the heading), v_z,d from the altitude error, ω_z,d from the heading error; v_y,d = 0
while flying to a destination, as in the thesis. Ours: Hovering and the other stationary states also hold
the horizontal position (world-frame PIDs with the horizontal gains), so the vehicle does not drift.

Safety, applied to every command: the horizontal velocity is scaled down to the stopping-distance limit
of the latest scan (services/flight/safety.py); without a fresh scan to blind_speed_limit. With no pose
for longer than pose_timeout the command is hover (zero velocities) whatever the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadscout.common import protocol as fi
from quadscout.common.config import VehicleParams
from quadscout.common.geometry import wrap_angle
from quadscout.common.protocol import (
    ControllerStatus,
    Goal,
    MissionOrder,
    VehicleCommand,
    VelocityRequest,
)
from quadscout.services.flight.params import FlightParams
from quadscout.services.flight.pid import PID
from quadscout.services.flight.safety import BlindSectorMemory, limit_velocity

_AIRBORNE = (
    fi.ASCENDING,
    fi.CORRECTING_HEADING,
    fi.FLYING_TO_DESTINATION,
    fi.HOVERING,
    fi.FOLLOWING_VELOCITY,
)
_MAX_DT = 0.5  # s; a longer gap between steps is not integrated (e.g. after a pause)

_AIRBORNE_STATES = (*_AIRBORNE, fi.LANDING)  # a restart takes these over armed


@dataclass(frozen=True)
class Resume:
    """What a restarted flight controller takes over (FlightController.resume): the earlier run's last
    flight/status (state, mode, mission_seq, goal_id and outcome, armed) and the path it was flying (the
    mission's goto or the navigator's goal, world m), altitude (m) of that path or None."""

    state: str
    mode: str
    mission_seq: int
    armed: bool
    goal_id: int | None = None
    outcome: str = ""
    path: tuple[tuple[float, float], ...] = ()
    altitude: float | None = None

    @property
    def airborne(self) -> bool:
        return self.armed and self.state in _AIRBORNE_STATES


def _clamp(v: float, limit: float) -> float:
    return max(-limit, min(limit, v))


class FlightController:
    """Drive it with the on_* callbacks and call step(stamp) at the control rate (e.g. 20-50 Hz sim time)."""

    def __init__(self, params: FlightParams | None = None, operating_altitude: float | None = None) -> None:
        """`operating_altitude` (m): the height to explore at; default the vehicle's ([vehicle])."""
        self.p = params or FlightParams()
        self.operating_altitude = (VehicleParams().operating_altitude if operating_altitude is None
                                   else float(operating_altitude))
        self.state = fi.GROUND_AT_REST
        self.mode = fi.MODE_MISSION
        self.armed = False
        self.outcome = fi.DESTINATION_NOT_REACHED
        self.reason = "initial"
        self.target_altitude = self.operating_altitude
        # Pose: stamp, x, y, z, yaw
        self._pose: tuple[float, float, float, float, float] | None = None
        self._scan: tuple[float | None, np.ndarray, np.ndarray, float, float] | None = None
        self._path: list[tuple[float, float]] = []
        self._wp = 0
        self._goal_id: int | None = None
        self._goal_from_nav = False
        self._path_done = True
        self._vel: tuple[float, VelocityRequest] | None = None
        self._hold: tuple[float, float] | None = None
        self._mission_seq = -1
        self._last_stamp: float | None = None
        self._speed_limit = math.inf
        self._land_ref: tuple[float, float, float] | None = None  # Landing: (stamp, z) of the last descent, t due
        self._rejoin = False  # a resumed path: pick the waypoint to go on from at the first pose
        self._blind = BlindSectorMemory()
        self._with_memory: tuple[object, tuple[np.ndarray, np.ndarray]] = (None, (np.zeros(0), np.zeros(0)))
        # contact evidence: the sonar (stamp of its last reading; since when it reads its minimum; whether it has
        # measured a range since the take-off) and since when the pose's vertical speed is ~0
        self._sonar_t: float | None = None
        self._sonar_min_since: float | None = None
        self._sonar_range = math.inf  # m, the last reading (at least min_range)
        self._sonar_blind = False  # the sonar read its minimum in the air: keep surface_clearance until clear of it
        self._ranged = False
        self._still_since: float | None = None
        self._climb_blocked_since: float | None = None
        self.pid_x = PID(self.p.horizontal)
        self.pid_z = PID(self.p.vertical)
        self.pid_yaw = PID(self.p.yaw)
        self.pid_hx = PID(self.p.horizontal)
        self.pid_hy = PID(self.p.horizontal)
        self.transitions: list[tuple[float | None, str, str, str]] = []  # (stamp, from, to, reason), recent

    # ------------------------------------------------------------------ inputs
    def on_pose(self, stamp: float, x: float, y: float, z: float, yaw: float, vz: float | None = None) -> None:
        """state/pose: position (m, world ENU; z = height above the floor), yaw (rad) and vertical speed vz (m/s,
        None: not known, then there is never contact evidence) at sim time stamp."""
        vals = (stamp, x, y, z, yaw)
        if all(math.isfinite(v) for v in vals):
            self._pose = (float(stamp), float(x), float(y), float(z), float(yaw))
            still = vz is not None and math.isfinite(vz) and abs(vz) < self.p.touchdown_speed
            if not still:
                self._still_since = None
            elif self._still_since is None:
                self._still_since = float(stamp)

    def on_sonar(self, stamp: float, range_m: float, min_range: float, max_range: float) -> None:
        """sensor/sonar: a range (m) with the sensor's limits (m); at or below min_range the sonar is at its
        minimum (on its legs, or something within ~0.15 m under it), at max_range it has no echo."""
        vals = (stamp, range_m, min_range, max_range)
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in vals):
            return
        self._sonar_t = float(stamp)
        self._sonar_range = max(float(range_m), float(min_range))
        if range_m <= min_range and self._ranged and self.state not in (fi.GROUND_AT_REST, fi.LANDED, fi.LANDING):
            self._sonar_blind = True
        if range_m <= min_range:
            if self._sonar_min_since is None:
                self._sonar_min_since = float(stamp)
            return
        self._sonar_min_since = None
        if range_m < max_range and self.state not in (fi.GROUND_AT_REST, fi.LANDED):
            self._ranged = True

    def on_scan(
        self,
        ranges: np.ndarray,
        angles: np.ndarray,
        stamp: float | None = None,
        range_min: float = 0.0,
        range_max: float = math.inf,
    ) -> None:
        """sensor/scan: ranges (m) and beam angles (rad, body frame, CCW from forward)."""
        r = np.asarray(ranges, dtype=float)
        a = np.asarray(angles, dtype=float)
        if r.shape != a.shape:
            raise ValueError(f"ranges {r.shape} and angles {a.shape} differ in shape")
        self._scan = (stamp, r, a, float(range_min), float(range_max))
        if self._pose is not None and len(a):  # remembered for the sector the LIDAR cannot see (safety.py)
            _, x, y, _, yaw = self._pose
            self._blind.add(self._pose[0] if stamp is None else stamp, (x, y, yaw), r, a, range_min, range_max)

    def on_goal(self, goal: Goal) -> None:
        """nav/goal: followed only in navigation mode; an empty path cancels (hover).

        A goal with the current goal_id is a repeat: ignored if its path is unchanged or already reached;
        a changed path (replanning) replaces the current one without stopping to correct the heading.
        """
        if self.mode != fi.MODE_NAVIGATION:
            return
        pts = [(float(x), float(y)) for x, y in goal.waypoints]
        if self._goal_from_nav or self.outcome == fi.DESTINATION_REACHED:
            if goal.goal_id == self._goal_id and pts and (pts == self._path or self._path_done):
                return  # a repeat of the current (or already reached) goal: nothing to do
            if goal.goal_id == self._goal_id and pts and self.state == fi.FLYING_TO_DESTINATION:
                # Same goal, replanned path: fly on (a large turn still triggers CorrectingHeading).
                self._path, self._wp = pts, 0
                return
        self._set_path(pts, goal.goal_id, from_nav=True, altitude=goal.altitude)

    def on_velocity(self, request: VelocityRequest, stamp: float) -> None:
        """nav/velocity at sim time stamp: followed in navigation mode while fresher than velocity_timeout."""
        if request.frame not in ("body", "world"):
            raise ValueError(f"velocity frame must be 'body' or 'world', not {request.frame!r}")
        if self.mode != fi.MODE_NAVIGATION:
            return
        vals = [request.vx, request.vy] + [
            v for v in (request.yaw_rate, request.heading, request.altitude) if v is not None
        ]
        if all(math.isfinite(v) for v in vals):
            self._vel = (float(stamp), request)

    def on_mission_command(self, cmd: MissionOrder) -> str:
        """mission/command. Returns "taken", "repeat" (a seq not newer than the last taken: the mission's periodic
        resend) or "rejected" (a seq more than mission_seq_window ahead of the last taken, or of 0 before any:
        adopting it would make every genuine later command look old)."""
        if cmd.kind not in fi.MISSION_COMMAND_KINDS:
            raise ValueError(
                f"unknown mission command {cmd.kind!r}; expected one of {fi.MISSION_COMMAND_KINDS}"
            )
        if cmd.seq <= self._mission_seq:
            return "repeat"
        if cmd.seq > max(self._mission_seq, 0) + self.p.mission_seq_window:
            return "rejected"
        self._mission_seq = cmd.seq
        airborne = self.state in _AIRBORNE
        if cmd.kind == "takeoff":
            self.target_altitude = cmd.altitude if cmd.altitude is not None else self.operating_altitude
            if self.state in (fi.GROUND_AT_REST, fi.LANDED):
                self.armed = True
                self._ranged = False
                self._hold = self._pose[1:3] if self._pose else None
                self._go(fi.ASCENDING, "takeoff command")
        elif cmd.kind == "navigate":
            self.mode = fi.MODE_NAVIGATION
        elif cmd.kind == "goto":
            self._enter_mission_mode()
            self._set_path(list(cmd.waypoints), None, from_nav=False, altitude=cmd.altitude)
        elif cmd.kind == "hold":
            self._enter_mission_mode()
            self._clear_path()
            if airborne and self.state != fi.ASCENDING:
                self._hover_here("hold command")
        elif cmd.kind == "land":
            self._enter_mission_mode()
            self._clear_path()
            if airborne:
                self._hold = self._pose[1:3] if self._pose else self._hold
                self._go(fi.LANDING, "land command")
            elif self.state == fi.GROUND_AT_REST:
                self.armed = False
        return "taken"

    def resume(self, previous: Resume) -> None:
        """Take the vehicle over from an earlier run of this controller (the service was restarted mid-mission).

        Airborne means airborne: the motors stay armed and the vehicle hovers where it is (the hold point is
        taken at the first pose) — or goes on landing or climbing — never a disarm. The mission seq, the mode and
        the goal come back, so the repeats of what was already taken are ignored as before; a goto (the way home)
        or a navigation goal that was being flown is flown again from the waypoint nearest the vehicle. A later
        mission command not yet taken is then taken as usual (`on_mission_command`).
        """
        pv = previous
        self._mission_seq = max(self._mission_seq, int(pv.mission_seq))
        self.mode = pv.mode if pv.mode in (fi.MODE_MISSION, fi.MODE_NAVIGATION) else self.mode
        if pv.altitude is not None and math.isfinite(pv.altitude) and pv.altitude > 0:
            self.target_altitude = float(pv.altitude)
        if not pv.airborne:
            if pv.state == fi.LANDED:
                self._go(fi.LANDED, "resumed after a restart: landed")
            return
        self.armed = True
        self._hold = None  # the first pose's position
        if pv.state == fi.LANDING:
            self._go(fi.LANDING, "resumed after a restart: landing")
            return
        if pv.state == fi.ASCENDING:
            self._go(fi.ASCENDING, "resumed after a restart: climbing")
            return
        self._go(fi.HOVERING, "resumed after a restart")
        path = pv.path
        if path and pv.outcome != fi.DESTINATION_REACHED:
            self._set_path(list(path), pv.goal_id, from_nav=pv.goal_id is not None, altitude=pv.altitude)
            self._rejoin = True
        elif pv.goal_id is not None:
            # the goal in hand was reached: its repeats stay repeats
            self._goal_id, self._goal_from_nav, self.outcome = pv.goal_id, True, pv.outcome or self.outcome

    def _rejoin_path(self, x: float, y: float) -> None:
        """A resumed path: go on from the waypoint after the segment nearest (x, y), not from its start."""
        self._rejoin = False
        pts = self._path
        if len(pts) < 2:
            return
        best, k_best = math.inf, 0
        for k in range(len(pts) - 1):
            (ax, ay), (bx, by) = pts[k], pts[k + 1]
            dx, dy = bx - ax, by - ay
            L2 = dx * dx + dy * dy
            u = 0.0 if L2 == 0 else min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / L2))
            d = math.hypot(ax + u * dx - x, ay + u * dy - y)
            if d < best:
                best, k_best = d, k
        self._wp = k_best + 1

    # ------------------------------------------------------------------ helpers
    def _go(self, state: str, reason: str) -> None:
        if state != self.state:
            self.transitions.append((self._last_stamp, self.state, state, reason))
            del self.transitions[:-100]
            if state in (fi.CORRECTING_HEADING, fi.FLYING_TO_DESTINATION):
                self.pid_x.reset()
            if state == fi.CORRECTING_HEADING:
                self.pid_yaw.reset()
            if state in (fi.HOVERING, fi.LANDING, fi.ASCENDING):
                self.pid_hx.reset()
                self.pid_hy.reset()
        self.state = state
        self.reason = reason

    def _enter_mission_mode(self) -> None:
        self.mode = fi.MODE_MISSION
        self._vel = None
        if self._goal_from_nav:
            self._clear_path()

    def _clear_path(self) -> None:
        self._path = []
        self._wp = 0
        self._path_done = True
        self._goal_from_nav = False

    def _set_path(
        self,
        waypoints: list[tuple[float, float]],
        goal_id: int | None,
        from_nav: bool,
        altitude: float | None,
    ) -> None:
        pts = [(float(x), float(y)) for x, y in waypoints if math.isfinite(x) and math.isfinite(y)]
        self._goal_id = goal_id
        self._goal_from_nav = from_nav
        if altitude is not None and math.isfinite(altitude):
            self.target_altitude = float(altitude)
        if not pts:
            self._clear_path()
            if self.state in (fi.CORRECTING_HEADING, fi.FLYING_TO_DESTINATION):
                self._hover_here("goal cancelled")
            return
        self._path = pts
        self._wp = 0
        self._path_done = False
        self.outcome = fi.DESTINATION_NOT_REACHED
        if self.state in (
            fi.HOVERING,
            fi.CORRECTING_HEADING,
            fi.FLYING_TO_DESTINATION,
            fi.FOLLOWING_VELOCITY,
        ):
            self._hold = self._pose[1:3] if self._pose else self._hold
            self._go(fi.CORRECTING_HEADING, "new destination")

    def _hover_here(self, reason: str) -> None:
        self._hold = self._pose[1:3] if self._pose else self._hold
        self._go(fi.HOVERING, reason)

    def _hold_xy(self, x: float, y: float, yaw: float, dt: float) -> tuple[float, float]:
        """Body-frame velocity that holds the hold point (world PIDs, rotated into the body frame)."""
        if self._hold is None:
            self._hold = (x, y)
        vwx = self.pid_hx.update(self._hold[0] - x, dt)
        vwy = self.pid_hy.update(self._hold[1] - y, dt)
        c, s = math.cos(yaw), math.sin(yaw)
        return c * vwx + s * vwy, -s * vwx + c * vwy

    def _remaining_after(self, i: int) -> float:
        return sum(math.dist(self._path[k], self._path[k + 1]) for k in range(i, len(self._path) - 1))

    def _altitude_setpoint(self, stamp: float) -> float:
        """The height (m above the floor) to hold: the mission's or the navigator's, raised over a surface the
        sonar came too near to measure (a counter under the flight path): see _over_surface."""
        return max(self._commanded_altitude(stamp), self._over_surface(stamp))

    def _commanded_altitude(self, stamp: float) -> float:
        """The mission's or the navigator's height (m above the floor)."""
        req = self._fresh_velocity(stamp) if self.state in (fi.HOVERING, fi.FOLLOWING_VELOCITY) else None
        return req.altitude if req is not None and req.altitude is not None else self.target_altitude

    def _over_surface(self, stamp: float) -> float:
        """Once the sonar has read its minimum in the air (something nearer under it than it can measure), the
        least height (m) that keeps surface_clearance of sonar range, z + clearance - range, until the
        commanded height clears the surface again; -inf otherwise (also landing, on the ground, sonar silent)."""
        p = self.p
        if (self.state in (fi.GROUND_AT_REST, fi.LANDED, fi.LANDING) or not self._ranged or self._pose is None
                or self._sonar_t is None or stamp - self._sonar_t > p.sonar_timeout):
            self._sonar_blind = False
            return -math.inf
        if not self._sonar_blind:
            return -math.inf
        need = self._pose[3] + p.surface_clearance - self._sonar_range
        if need <= self._commanded_altitude(stamp):
            self._sonar_blind = False  # past the surface: back to the commanded height
            return -math.inf
        return need

    def _fresh_velocity(self, stamp: float) -> VelocityRequest | None:
        if self.mode != fi.MODE_NAVIGATION or self._vel is None:
            return None
        t, req = self._vel
        return req if stamp - t <= self.p.velocity_timeout else None

    # ------------------------------------------------------------------ step
    def step(self, stamp: float) -> tuple[VehicleCommand, bool, ControllerStatus]:
        """Advance to sim time `stamp` (s) and return (cmd/vel command, cmd/arm, flight/status)."""
        p = self.p
        dt = 0.0 if self._last_stamp is None else min(max(stamp - self._last_stamp, 0.0), _MAX_DT)
        self._last_stamp = stamp
        stale = self._pose is None or stamp - self._pose[0] > p.pose_timeout
        vx = vy = vz = wz = 0.0

        if self.state in (fi.GROUND_AT_REST, fi.LANDED):
            self.armed = False if self.state == fi.LANDED else self.armed
        elif stale:
            # Hover: zero velocity; hector's own controller holds it. Reset so the loops restart clean.
            for pid in (self.pid_x, self.pid_z, self.pid_yaw, self.pid_hx, self.pid_hy):
                pid.reset()
        else:
            _, x, y, z, yaw = self._pose
            if self._rejoin:
                self._rejoin_path(x, y)
            vz = self.pid_z.update(self._altitude_setpoint(stamp) - z, dt)
            if self.state == fi.ASCENDING:
                vx, vy = self._hold_xy(x, y, yaw, dt)
                if abs(self.target_altitude - z) < p.altitude_tolerance:
                    self._hover_here("at operating altitude")
            elif self.state == fi.LANDING:
                vx, vy = self._hold_xy(x, y, yaw, dt)
                vz = -p.land_speed
                if self._contact(stamp):
                    self.armed = False
                    vx = vy = vz = 0.0
                    self._go(fi.LANDED, f"touched down (sonar at its minimum, no descent for "
                             f"{p.touchdown_time:.1f} s at z = {z:.2f} m)")
            elif self.state == fi.FOLLOWING_VELOCITY:
                req = self._fresh_velocity(stamp)
                if req is None:
                    self._hover_here("velocity request lapsed")
                    vx, vy = self._hold_xy(x, y, yaw, dt)
                else:
                    vx, vy, vz, wz = self._follow_velocity(req, z, yaw, dt)
            if self.state == fi.HOVERING:
                if not self._path_done:
                    self._go(fi.CORRECTING_HEADING, "new destination")
                elif self._fresh_velocity(stamp) is not None:
                    self._go(fi.FOLLOWING_VELOCITY, "velocity request")
                    vx, vy, vz, wz = self._follow_velocity(self._fresh_velocity(stamp), z, yaw, dt)
                else:
                    vx, vy = self._hold_xy(x, y, yaw, dt)
            if self.state in (fi.CORRECTING_HEADING, fi.FLYING_TO_DESTINATION):
                vx, vy, wz = self._to_destination(x, y, yaw, dt)
            if self._on_the_ground_unexpectedly(stamp, z):
                self.armed = False
                vx = vy = vz = wz = 0.0
                self._clear_path()
                self._go(fi.LANDED, f"on the ground unexpectedly (sonar at its minimum, no climb for "
                         f"{p.crash_time:.1f} s although commanded, at z = {z:.2f} m)")

        # Limits, then safety.
        speed = math.hypot(vx, vy)
        if speed > p.max_speed:
            vx, vy = vx * p.max_speed / speed, vy * p.max_speed / speed
        vz = _clamp(vz, p.max_climb_rate) if self.state != fi.LANDING else vz
        wz = _clamp(wz, p.max_yaw_rate)
        vx, vy, self._speed_limit = self._safe(vx, vy, stamp)
        return VehicleCommand(vx, vy, vz, wz), self.armed, self._status(stamp, stale)

    def _contact(self, stamp: float) -> bool:
        """Evidence of contact with the surface under the vehicle: a fresh sonar reading at its minimum range and
        the pose's vertical speed ~0, both for touchdown_time (never the estimated height alone)."""
        p = self.p
        held = p.touchdown_time - 1e-9
        return (self._sonar_t is not None and stamp - self._sonar_t <= p.sonar_timeout
                and self._sonar_min_since is not None and stamp - self._sonar_min_since >= held
                and self._still_since is not None and stamp - self._still_since >= held)

    def _on_the_ground_unexpectedly(self, stamp: float, z: float) -> bool:
        """Airborne once since the take-off (the sonar measured a range), now in contact while a climb is
        commanded, for crash_time: the vehicle lies on something and cannot climb (motors failed, say)."""
        p = self.p
        if self.state in (fi.GROUND_AT_REST, fi.LANDED, fi.LANDING) or not self._ranged:
            self._climb_blocked_since = None
            return False
        # the commanded height, not the clearance over what is below: hovering just over a bench the sonar reads
        # its minimum while the vehicle climbs away from it, which is no crash
        blocked = self._contact(stamp) and self._commanded_altitude(stamp) - z > p.altitude_tolerance
        if not blocked:
            self._climb_blocked_since = None
            return False
        if self._climb_blocked_since is None:
            self._climb_blocked_since = stamp
        return stamp - self._climb_blocked_since >= p.crash_time - 1e-9

    def _follow_velocity(
        self, req: VelocityRequest, z: float, yaw: float, dt: float
    ) -> tuple[float, float, float, float]:
        vx, vy = req.vx, req.vy
        if req.frame == "world":
            c, s = math.cos(yaw), math.sin(yaw)
            vx, vy = c * req.vx + s * req.vy, -s * req.vx + c * req.vy
        vz = self.pid_z.last_output
        if req.yaw_rate is not None:
            wz = req.yaw_rate
        elif req.heading is not None:
            wz = self.pid_yaw.update(float(wrap_angle(req.heading - yaw)), dt)
        else:
            wz = 0.0
        return vx, vy, vz, wz

    def _to_destination(self, x: float, y: float, yaw: float, dt: float) -> tuple[float, float, float]:
        p = self.p
        # Pass waypoints that are already close (the last one only within position_tolerance).
        while True:
            tx, ty = self._path[self._wp]
            dist = math.hypot(tx - x, ty - y)
            last = self._wp == len(self._path) - 1
            if last and dist < p.position_tolerance:
                self._path_done = True
                self.outcome = fi.DESTINATION_REACHED
                self._hold = (tx, ty)
                self._go(fi.HOVERING, "destination reached")
                return (*self._hold_xy(x, y, yaw, dt), 0.0)
            if not last and dist < p.waypoint_tolerance:
                self._wp += 1
                continue
            break
        e_psi = float(wrap_angle(math.atan2(ty - y, tx - x) - yaw))
        if self.state == fi.CORRECTING_HEADING:
            wz = self.pid_yaw.update(e_psi, dt)
            vx, vy = self._hold_xy(x, y, yaw, dt)
            if abs(e_psi) < p.heading_tolerance:
                self._go(fi.FLYING_TO_DESTINATION, "heading corrected")
            return vx, vy, wz
        if abs(e_psi) > p.heading_recorrect and dist > p.position_tolerance:
            self._hold = (x, y)
            self._go(fi.CORRECTING_HEADING, "heading error too large")
            return (*self._hold_xy(x, y, yaw, dt), self.pid_yaw.update(e_psi, dt))
        # eq. 3.51: position error in the heading direction = what is left of the path, projected on the
        # heading, so the vehicle does not brake at every intermediate waypoint.
        e_x = dist * math.cos(e_psi) + self._remaining_after(self._wp)
        vx = self.pid_x.update(e_x, dt)
        # Keep pointing at the waypoint (eq. 3.53) except in the last half-metre, where the bearing is noisy.
        wz = self.pid_yaw.update(e_psi, dt) if dist > 2 * p.position_tolerance else 0.0
        return vx, 0.0, wz

    def _safe(self, vx: float, vy: float, stamp: float) -> tuple[float, float, float]:
        p = self.p
        scan = self._scan
        fresh = scan is not None and (scan[0] is None or stamp - scan[0] <= p.scan_timeout)
        if not fresh:
            speed = math.hypot(vx, vy)
            if speed > p.blind_speed_limit:
                s = p.blind_speed_limit / speed
                return vx * s, vy * s, p.blind_speed_limit
            return vx, vy, p.blind_speed_limit
        r, a = self.scan_with_memory()
        _, _, _, rmin, rmax = scan
        return limit_velocity(
            vx, vy, r, a, p.max_deceleration, p.reaction_time, p.vehicle_radius, p.safety_margin, rmin, rmax
        )

    def scan_with_memory(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest scan's (ranges, angles), body frame, with the recently seen points that now lie in the
        LIDAR's blind sector (BlindSectorMemory): what the stopping limits look at."""
        st, r, a, _, _ = self._scan
        if self._pose is None or not len(a):
            return r, a
        key = (st, self._pose, id(r))
        if self._with_memory[0] != key:  # once per new scan or pose (the drift limit asks again in the same tick)
            _, x, y, _, yaw = self._pose
            br, ba = self._blind.blind_points((x, y, yaw), float(a.min()), float(a.max()))
            both = (r, a) if not len(br) else (np.concatenate([r, br]), np.concatenate([a, ba]))
            self._with_memory = (key, both)
        return self._with_memory[1]

    def _status(self, stamp: float, stale: bool) -> ControllerStatus:
        dest = None
        if self._path and not (self._path_done and self.outcome != fi.DESTINATION_REACHED):
            tx, ty = self._path[min(self._wp, len(self._path) - 1)]
            dest = (tx, ty, self.target_altitude)
        pos = self._pose[1:4] if self._pose else None
        return ControllerStatus(
            stamp=stamp,
            state=self.state,
            mode=self.mode,
            armed=self.armed,
            outcome=self.outcome,
            goal_id=self._goal_id,
            destination=dest,
            waypoint_index=self._wp,
            waypoint_count=len(self._path),
            position=pos,
            yaw=self._pose[4] if self._pose else None,
            pose_stale=stale,
            speed_limit=self._speed_limit,
            mission_seq=self._mission_seq,
            reason=self.reason,
        )
