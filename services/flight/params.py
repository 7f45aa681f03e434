"""Parameters of the flight controller.

The defaults are ours (faster than the thesis, tested in the closed-loop unit test and marked "ours" in the
docs); `thesis_profile()` returns the thesis's values (section 3.4.3.3: OperatingAltitude 0.5 m,
Kp 0.1, Ki 0.0005, Kd 0.00005 on every loop). The thesis does not give its ThresholdParameters; the
thesis profile keeps our thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass
class PIDGains:
    """Gains and limits of one PID loop (eqs. 3.51-3.53). Units depend on the loop (see FlightParams)."""

    kp: float = field(default=0.1, metadata={"doc": "proportional gain", "min": 0.0})
    ki: float = field(default=0.0005, metadata={"doc": "integral gain", "min": 0.0})
    kd: float = field(default=0.00005, metadata={"doc": "derivative gain", "min": 0.0})
    integral_limit: float = field(
        default=1.0, metadata={"doc": "anti-windup clamp on |ki * integral of e| (output units)", "min": 0.0}
    )
    output_limit: float = field(default=1.0, metadata={"doc": "clamp on |output|", "min": 0.0})


@dataclass
class FlightParams:
    """Flight controller parameters. Distances m, angles rad, times s of sim time, speeds m/s, rad/s."""

    # Ours (faster than the thesis's Kp 0.1: at Kp 0.1 the last metre to a destination takes > 20 s).
    horizontal: PIDGains = field(
        default_factory=lambda: PIDGains(kp=0.8, ki=0.02, kd=0.05, integral_limit=0.2, output_limit=1.0),
        metadata={"doc": "eq. 3.51: heading-direction velocity (m/s) from position error (m)"},
    )
    vertical: PIDGains = field(
        default_factory=lambda: PIDGains(kp=1.2, ki=0.05, kd=0.05, integral_limit=0.2, output_limit=0.6),
        metadata={"doc": "eq. 3.52: vertical velocity (m/s) from altitude error (m)"},
    )
    yaw: PIDGains = field(
        default_factory=lambda: PIDGains(kp=1.5, ki=0.0, kd=0.05, integral_limit=0.2, output_limit=1.2),
        metadata={"doc": "eq. 3.53: yaw rate (rad/s) from heading error (rad)"},
    )
    altitude_tolerance: float = field(
        default=0.08,
        metadata={"doc": "within this of OperatingAltitude the ascent ends", "unit": "m", "min": 0.01},
    )
    heading_tolerance: float = field(
        default=0.08,
        metadata={
            "doc": "CorrectingHeading ends within this heading error",
            "unit": "rad",
            "min": 0.005,
            "max": 1.0,
        },
    )
    heading_recorrect: float = field(
        default=0.6,
        metadata={
            "doc": "while flying, a heading error above this returns to CorrectingHeading",
            "unit": "rad",
            "min": 0.05,
            "max": 3.2,
        },
    )
    position_tolerance: float = field(
        default=0.25,
        metadata={"doc": "final destination reached within this distance", "unit": "m", "min": 0.02},
    )
    waypoint_tolerance: float = field(
        default=0.5,
        metadata={"doc": "intermediate waypoint of a path passed within this", "unit": "m", "min": 0.02},
    )
    max_speed: float = field(
        default=1.0, metadata={"doc": "horizontal speed limit", "unit": "m/s", "min": 0.05}
    )
    max_climb_rate: float = field(default=0.6, metadata={"doc": "|vz| limit", "unit": "m/s", "min": 0.05})
    max_yaw_rate: float = field(
        default=1.2, metadata={"doc": "|yaw rate| limit", "unit": "rad/s", "min": 0.05}
    )
    land_speed: float = field(
        default=0.3, metadata={"doc": "descent rate when landing", "unit": "m/s", "min": 0.05}
    )
    # Touch-down needs contact, never the estimate alone: on its legs the sonar reads its minimum (it sits ~5 cm
    # over the floor, the EZ4 reads 6 in for anything nearer) and the vehicle does not descend although it is
    # told to, which with a velocity-commanded autopilot means its thrust has wound down below hover.
    touchdown_time: float = field(
        default=0.5,
        metadata={
            "doc": "touch-down: the sonar at its minimum range and the vertical speed below touchdown_speed, "
            "both for this long, while descending is commanded (Landing)",
            "unit": "s",
            "min": 0.05,
        },
    )
    touchdown_speed: float = field(
        default=0.1, metadata={"doc": "see touchdown_time: |vertical speed| of the pose below this", "unit": "m/s",
                               "min": 0.0}
    )
    sonar_timeout: float = field(
        default=0.3, metadata={"doc": "a sonar reading older than this is no evidence of contact", "unit": "s",
                               "min": 0.01}
    )
    crash_time: float = field(
        default=1.0,
        metadata={
            "doc": "airborne (the sonar has measured a range since take-off), contact (as touch-down) while a "
            "climb is commanded for this long: the vehicle is on the ground unexpectedly (its motors failed, "
            "say); it is disarmed and reports Landed",
            "unit": "s",
            "min": 0.1,
        },
    )
    # Vertical clearance over what is below (furniture): at its minimum range (something within ~0.15 m under
    # it) the sonar measures nothing, the vehicle is near a collision and the estimator has lost its height
    # reference. Only then, not over every desk: each climb over furniture is a ramp of sonar readings, and
    # the estimator's ground-level track is at its weakest on ramps.
    surface_clearance: float = field(
        default=0.3,
        metadata={
            "doc": "once the sonar reads its minimum in the air (not landing), the altitude setpoint rises "
            "to keep this much sonar range (along its axis) until the commanded height clears the surface",
            "unit": "m",
            "min": 0.0,
        },
    )
    # Safety: stopping-distance speed limit.
    max_deceleration: float = field(
        default=1.5,
        metadata={"doc": "braking deceleration the vehicle can rely on", "unit": "m/s^2", "min": 0.1},
    )
    reaction_time: float = field(
        default=0.25,
        metadata={"doc": "delay before braking starts (control + scan latency)", "unit": "s", "min": 0.0},
    )
    vehicle_radius: float = field(
        default=0.3,
        metadata={"doc": "horizontal radius of the vehicle incl. rotors", "unit": "m", "min": 0.0},
    )
    safety_margin: float = field(
        default=0.2, metadata={"doc": "clearance kept after stopping", "unit": "m", "min": 0.0}
    )
    scan_timeout: float = field(
        default=0.5, metadata={"doc": "a scan older than this is ignored", "unit": "s", "min": 0.01}
    )
    blind_speed_limit: float = field(
        default=0.0,
        metadata={"doc": "horizontal speed limit without a fresh scan", "unit": "m/s", "min": 0.0},
    )
    # Commands.
    mission_seq_window: int = field(
        default=100,
        metadata={"doc": "a mission/command whose seq is more than this ahead of the last one taken is rejected, "
                         "not adopted (one command far ahead would make every genuine later one look old)",
                  "min": 1},
    )
    # Staleness of inputs.
    pose_timeout: float = field(
        default=0.3, metadata={"doc": "no pose for longer than this: hover", "unit": "s", "min": 0.01}
    )
    velocity_timeout: float = field(
        default=0.5,
        metadata={"doc": "a velocity request older than this lapses: hover", "unit": "s", "min": 0.01},
    )


def thesis_profile() -> FlightParams:
    """The thesis's values: OperatingAltitude 0.5 m, Kp 0.1, Ki 0.0005, Kd 0.00005 on the three loops.

    Output limits and thresholds are ours (the thesis gives none).
    """
    p = FlightParams()
    g = dict(kp=0.1, ki=0.0005, kd=0.00005)
    return replace(
        p,
        horizontal=replace(p.horizontal, **g),
        vertical=replace(p.vertical, **g),
        yaw=replace(p.yaw, **g),
    )
