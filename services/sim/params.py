"""Parameters of the simulator: physics, the vehicle's low-level controller, failsafe, collisions, start.

The one place for their defaults (the vehicle's physical constants are in services/sim/vehicle.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ControllerGains:
    """hector_quadrotor-style cascaded PID (thesis Fig. 3.6): velocity -> attitude -> body rate.

    Units: the velocity loop outputs an acceleration (m/s² per m/s of error), the attitude loop an angular
    rate (rad/s per rad), the rate loop an angular acceleration (rad/s² per rad/s), times the inertia.
    """

    vel_xy_p: float = field(
        default=2.0, metadata={"doc": "horizontal velocity loop P", "unit": "1/s", "min": 0.0, "max": 50.0}
    )
    vel_xy_i: float = field(
        default=0.5, metadata={"doc": "horizontal velocity loop I", "unit": "1/s²", "min": 0.0, "max": 50.0}
    )
    vel_xy_d: float = field(
        default=0.0,
        metadata={
            "doc": "horizontal velocity loop D (on the measured acceleration)",
            "unit": "1",
            "min": 0.0,
            "max": 5.0,
        },
    )
    vel_z_p: float = field(
        default=4.0, metadata={"doc": "vertical velocity loop P", "unit": "1/s", "min": 0.0, "max": 50.0}
    )
    vel_z_i: float = field(
        default=2.0, metadata={"doc": "vertical velocity loop I", "unit": "1/s²", "min": 0.0, "max": 50.0}
    )
    vel_z_d: float = field(
        default=0.0,
        metadata={
            "doc": "vertical velocity loop D (on the measured acceleration)",
            "unit": "1",
            "min": 0.0,
            "max": 5.0,
        },
    )
    vel_i_band: float = field(
        default=0.3,
        metadata={
            "doc": "velocity integrators run only while |error| is below this (integral separation)",
            "unit": "m/s",
            "min": 0.0,
            "max": 10.0,
        },
    )
    vel_i_limit: float = field(
        default=3.0,
        metadata={
            "doc": "bound of each velocity integrator's contribution",
            "unit": "m/s²",
            "min": 0.0,
            "max": 20.0,
        },
    )
    acc_z_max: float = field(
        default=5.0,
        metadata={
            "doc": "largest vertical acceleration asked of the thrust (either sign)",
            "unit": "m/s²",
            "min": 0.5,
            "max": 20.0,
        },
    )
    att_p: float = field(
        default=6.0, metadata={"doc": "roll/pitch attitude loop P", "unit": "1/s", "min": 0.0, "max": 100.0}
    )
    rate_max: float = field(
        default=3.0,
        metadata={
            "doc": "largest roll/pitch rate the attitude loop asks for",
            "unit": "rad/s",
            "min": 0.1,
            "max": 20.0,
        },
    )
    rate_rp_p: float = field(
        default=20.0, metadata={"doc": "roll/pitch rate loop P", "unit": "1/s", "min": 0.0, "max": 500.0}
    )
    rate_rp_i: float = field(
        default=5.0, metadata={"doc": "roll/pitch rate loop I", "unit": "1/s²", "min": 0.0, "max": 500.0}
    )
    rate_yaw_p: float = field(
        default=10.0, metadata={"doc": "yaw rate loop P", "unit": "1/s", "min": 0.0, "max": 500.0}
    )
    rate_yaw_i: float = field(
        default=10.0, metadata={"doc": "yaw rate loop I", "unit": "1/s²", "min": 0.0, "max": 500.0}
    )
    rate_i_limit: float = field(
        default=20.0,
        metadata={
            "doc": "bound of each rate integrator's contribution",
            "unit": "rad/s²",
            "min": 0.0,
            "max": 500.0,
        },
    )
    tilt_max: float = field(
        default=0.35,
        metadata={
            "doc": "tilt limit of the attitude setpoint (hector: 0.35 rad = 20 deg)",
            "unit": "rad",
            "min": 0.02,
            "max": 1.2,
        },
    )


@dataclass
class SimParams:
    """The simulator service's parameters."""

    physics_hz: float = field(
        default=400.0,
        metadata={"doc": "physics and controller step rate", "unit": "Hz", "min": 240.0, "max": 2000.0},
    )
    truth_hz: float = field(
        default=200.0,
        metadata={
            "doc": "rate of sim/truth (must divide physics_hz)",
            "unit": "Hz",
            "min": 100.0,
            "max": 1000.0,
        },
    )
    clock_hz: float = field(
        default=50.0,
        metadata={
            "doc": "rate of sim/clock without lockstep (must divide truth_hz); in lockstep the clock goes out "
                   "with each progress report, every stack.sync_period of sim time",
            "unit": "Hz",
            "min": 1.0,
            "max": 1000.0,
        },
    )
    solver_iterations: int = field(
        default=10,
        metadata={"doc": "pybullet constraint solver iterations (contacts only)", "min": 1, "max": 200},
    )
    wind: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata={"doc": "steady wind, world frame (v_w of eq. 3.33)", "unit": "m/s"}
    )
    gust_std: float = field(
        default=0.0,
        metadata={
            "doc": "std of a random gust force (white, per physics step, seeded), world frame",
            "unit": "N",
            "min": 0.0,
            "max": 20.0,
        },
    )

    # --- commands and failsafe ---
    cmd_timeout: float = field(
        default=0.5,
        metadata={
            "doc": "no accepted cmd/vel for this long (sim time): hover in place",
            "unit": "s",
            "min": 0.01,
            "max": 10.0,
        },
    )
    max_vxy: float = field(
        default=3.0,
        metadata={
            "doc": "commanded horizontal speed beyond this is clamped (direction kept)",
            "unit": "m/s",
            "min": 0.1,
            "max": 20.0,
        },
    )
    max_vz: float = field(
        default=1.5,
        metadata={
            "doc": "commanded vertical speed beyond this is clamped",
            "unit": "m/s",
            "min": 0.1,
            "max": 10.0,
        },
    )
    max_yaw_rate: float = field(
        default=2.0,
        metadata={
            "doc": "commanded yaw rate beyond this is clamped",
            "unit": "rad/s",
            "min": 0.1,
            "max": 10.0,
        },
    )

    # --- collisions ---
    # The sim reports floor contacts with their speed and the metrics service judges them (metrics'
    # safe_landing_speed): a gentle touch-down is reported too, so that what is not reported is only resting.
    landing_speed: float = field(
        default=0.1,
        metadata={
            "doc": "a floor contact at this speed or faster is reported on sim/collision (with its speed); slower "
            "is resting on the floor",
            "unit": "m/s",
            "min": 0.0,
            "max": 10.0,
        },
    )
    separation_time: float = field(
        default=0.5,
        metadata={
            "doc": "a contact ends after this long without touching (one event per contact)",
            "unit": "s",
            "min": 0.0,
            "max": 5.0,
        },
    )

    # --- crash detection (as autopilots have: a flipped vehicle is disarmed) ---
    crash_tilt: float = field(
        default=1.2,
        metadata={
            "doc": "tilt beyond which the vehicle counts as flipped (0: never disarm)",
            "unit": "rad",
            "min": 0.0,
            "max": 3.2,
        },
    )
    crash_time: float = field(
        default=0.3,
        metadata={
            "doc": "flipped for this long (sim time): motors are cut (disarmed)",
            "unit": "s",
            "min": 0.0,
            "max": 10.0,
        },
    )

    # --- fault injection ---
    motor_failure_at: float = field(
        default=-1.0,
        metadata={
            "doc": "at this sim time every rotor fails and stays failed (thrust 0, arming ignored): a drop test; "
            "negative: never",
            "unit": "s",
            "min": -1.0,
        },
    )

    # --- start ---
    start_pose: tuple[float, ...] = field(
        default=(),
        metadata={"doc": "explicit start (x, y, yaw) in m, m, rad; empty: the world's start `stack.start`"},
    )

    gains: ControllerGains = field(default_factory=ControllerGains)

    def validate(self) -> None:
        """Raise ValueError naming the field when a value is out of range or inconsistent."""
        ratio = self.physics_hz / self.truth_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"truth_hz ({self.truth_hz}) must divide physics_hz ({self.physics_hz})")
        ratio = self.truth_hz / self.clock_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"clock_hz ({self.clock_hz}) must divide truth_hz ({self.truth_hz})")
        if len(self.wind) != 3:
            raise ValueError(f"wind must be 3 numbers (m/s), got {self.wind!r}")
        if len(self.start_pose) not in (0, 3):
            raise ValueError(f"start_pose must be empty or (x, y, yaw), got {self.start_pose!r}")
