"""Parameters of the mission ("search and rescue", thesis §3.4.3.3). The thesis gives none: all are ours."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class MissionParams:
    """Times in s of sim time, distances in m."""

    operating_altitude: float | None = field(
        default=None,
        metadata={
            "doc": "takeoff altitude; None: the vehicle's operating_altitude",
            "unit": "m",
            "min": 0.2,
            "max": 10.0,
        },
    )
    time_limit: float = field(
        default=1800.0,
        metadata={"doc": "exploring ends at this mission time: return and land", "unit": "s", "min": 1.0},
    )
    takeoff_timeout: float = field(
        default=30.0, metadata={"doc": "not airborne by then: land (abort)", "unit": "s", "min": 1.0}
    )
    return_timeout: float = field(
        default=300.0, metadata={"doc": "not home by then: land where it is", "unit": "s", "min": 1.0}
    )
    return_replan_time: float = field(
        default=15.0,
        metadata={
            "doc": "no progress along the path home (return_stuck_distance) for this long: fly the "
            "navigation's newest path home from where the vehicle is",
            "unit": "s",
            "min": 1.0,
        },
    )
    return_stuck_time: float = field(
        default=60.0,
        metadata={
            "doc": "no progress along the path home for this long, and no path home in the known map (or "
            "still none after re-planning): land where it is",
            "unit": "s",
            "min": 1.0,
        },
    )
    return_stuck_distance: float = field(
        default=0.5, metadata={"doc": "progress: the path left home got this much shorter", "unit": "m",
                               "min": 0.0}
    )
    land_timeout: float = field(
        default=60.0,
        metadata={"doc": "not landed by then: report it and keep commanding land", "unit": "s", "min": 1.0},
    )
    flight_status_timeout: float = field(
        default=2.0, metadata={"doc": "flight/status older than this counts as lost", "unit": "s", "min": 0.1}
    )
    resend_period: float = field(
        default=1.0,
        metadata={"doc": "the current command is repeated this often (same seq)", "unit": "s", "min": 0.05},
    )
