"""The contract between flight, mission and navigation: state names, outcomes, modes, mission phases, and
the plain dataclasses the pure algorithm modules exchange (each service's main maps them to bus messages).

Frames: world ENU (x east, y north, z up, m); "body" here is the yaw-only body frame of hector_quadrotor's
cmd_vel (x forward, y left, z up, horizontal: rotated from the world by the yaw alone).
"""

from __future__ import annotations

from dataclasses import dataclass, field

# Mission phases (thesis §3.4.3.3, the Mission Controller): mission/status `phase`.
IDLE = "Idle"
TAKING_OFF = "TakingOff"
EXPLORING = "Exploring"  # navigation steers only in this phase
RETURNING = "Returning"
PHASE_LANDING = "Landing"
PHASE_LANDED = "Landed"
PHASES = (IDLE, TAKING_OFF, EXPLORING, RETURNING, PHASE_LANDING, PHASE_LANDED)

# Flight states (thesis Algorithms 2-3, plus our Landing/Landed for the mission's end and FollowingVelocity
# for the reactive navigation algorithms' velocity requests).
GROUND_AT_REST = "GroundAtRest"
ASCENDING = "AscendingToFlightAltitude"
CORRECTING_HEADING = "CorrectingHeading"
FLYING_TO_DESTINATION = "FlyingToDestination"
HOVERING = "Hovering"
FOLLOWING_VELOCITY = "FollowingVelocity"
LANDING = "Landing"
LANDED = "Landed"
STATES = (
    GROUND_AT_REST,
    ASCENDING,
    CORRECTING_HEADING,
    FLYING_TO_DESTINATION,
    HOVERING,
    FOLLOWING_VELOCITY,
    LANDING,
    LANDED,
)

DESTINATION_REACHED = "DestinationReached"
DESTINATION_NOT_REACHED = "DestinationNotReached"

# Who the controller listens to for goals and velocities.
MODE_MISSION = "mission"  # only mission commands (takeoff, goto, hold, land)
MODE_NAVIGATION = "navigation"  # nav/goal and nav/velocity are followed


@dataclass(frozen=True)
class Goal:
    """A destination or a path (nav/goal): waypoints (x, y), world frame, m; the last is the destination.

    `goal_id` is echoed in ControllerStatus so navigation knows which goal was reached. An empty path cancels
    the current goal (hover). `altitude` (m) overrides OperatingAltitude when given.
    """

    waypoints: tuple[tuple[float, float], ...]
    goal_id: int = 0
    altitude: float | None = None


@dataclass(frozen=True)
class VelocityRequest:
    """A velocity request (nav/velocity) from a reactive navigation algorithm.

    frame: "body" (yaw-only body frame: vx forward, vy left) or "world" (vx east, vy north), m/s.
    Heading: either `yaw_rate` (rad/s, CCW) or `heading` (world yaw, rad, held by the yaw PID); neither
    holds the current heading. Altitude: `altitude` (m) held by the vertical PID, else OperatingAltitude.
    """

    vx: float
    vy: float
    frame: str = "body"
    yaw_rate: float | None = None
    heading: float | None = None
    altitude: float | None = None


@dataclass(frozen=True)
class MissionOrder:
    """A command from the mission (mission/command). `seq` increases per new command; repeats are ignored.

    kind:
      "takeoff"  arm and climb to `altitude` (or OperatingAltitude), then hover (mode mission);
      "navigate" follow nav/goal and nav/velocity (mode navigation);
      "goto"     fly the `waypoints` path (world, m) and hover there (mode mission);
      "hold"     hover where it is (mode mission);
      "land"     descend where it is, then disarm.
    """

    kind: str
    seq: int
    waypoints: tuple[tuple[float, float], ...] = ()
    altitude: float | None = None


MISSION_COMMAND_KINDS = ("takeoff", "navigate", "goto", "hold", "land")


@dataclass(frozen=True)
class VehicleCommand:
    """cmd/vel, hector cmd_vel style: vx, vy, vz (m/s) in the yaw-only body frame, yaw_rate (rad/s, CCW)."""

    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    yaw_rate: float = 0.0


@dataclass(frozen=True)
class ControllerStatus:
    """flight/status."""

    stamp: float
    state: str
    mode: str
    armed: bool
    outcome: str  # DESTINATION_REACHED or DESTINATION_NOT_REACHED (for the current / last goal)
    goal_id: int | None  # id of the current / last nav goal (None for mission gotos and before any goal)
    destination: tuple[float, float, float] | None  # current waypoint (x, y, z), world, m
    waypoint_index: int
    waypoint_count: int
    position: tuple[float, float, float] | None  # last pose (x, y, z), world, m
    yaw: float | None
    pose_stale: bool
    speed_limit: float  # stopping-distance limit applied this step (m/s; inf when unconstrained)
    mission_seq: int  # seq of the last mission command accepted (-1 before any)
    reason: str = ""  # why the last transition happened (human readable)
    extra: dict = field(default_factory=dict)
