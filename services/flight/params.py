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
    landed_altitude: float = field(
        default=0.08,
        metadata={"doc": "below this height the vehicle counts as landed", "unit": "m", "min": 0.0},
    )
    land_stall_time: float = field(
        default=2.0,
        metadata={
            "doc": "Landing: no descent (land_stall_distance) for this long, after the expected descent time, "
            "counts as touched down (the pose's z on the ground need not read below landed_altitude)",
            "unit": "s",
            "min": 0.1,
        },
    )
    land_stall_distance: float = field(
        default=0.03, metadata={"doc": "see land_stall_time", "unit": "m", "min": 0.0}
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
