"""Parameters of the sensor models: the one place for their defaults (docs/sensors.md gives the sources).

Frames: body FLU. Where each sensor sits on the body is the vehicle's (`[vehicle]`, common/config.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class LidarParams:
    """Hokuyo UTM-30LX (datasheet: 0.1–30 m, 270°, 0.25° step = 1081 steps, 25 ms/scan)."""

    rate: float = field(default=40.0, metadata={"doc": "scan rate", "unit": "Hz", "min": 0.1, "max": 1000.0})
    n_beams: int = field(default=1081, metadata={"doc": "beams per scan", "min": 2, "max": 100000})
    fov: float = field(
        default=math.radians(270.0),
        metadata={"doc": "field of view, centred on body +x", "unit": "rad", "min": 0.01, "max": 2 * math.pi},
    )
    range_min: float = field(
        default=0.1, metadata={"doc": "closer returns read 0 (invalid)", "unit": "m", "min": 0.0, "max": 10.0}
    )
    range_max: float = field(
        default=30.0, metadata={"doc": "no return reads range_max", "unit": "m", "min": 0.5, "max": 1000.0}
    )
    sigma: float = field(
        default=0.01, metadata={"doc": "Gaussian range noise (1 sigma)", "unit": "m", "min": 0.0, "max": 1.0}
    )


@dataclass
class ImuParams:
    """A MEMS IMU: the ADIS16448 noise figures of the RotorS/PX4 Gazebo IMU plugin; an AHRS output."""

    rate: float = field(
        default=200.0, metadata={"doc": "sample rate", "unit": "Hz", "min": 1.0, "max": 10000.0}
    )
    gyro_noise_density: float = field(
        default=0.0003394, metadata={"doc": "gyro white noise", "unit": "rad/s/sqrt(Hz)", "min": 0.0}
    )
    gyro_bias_random_walk: float = field(
        default=3.8785e-5, metadata={"doc": "gyro bias diffusion", "unit": "rad/s^2/sqrt(Hz)", "min": 0.0}
    )
    gyro_bias_tau: float = field(
        default=1000.0, metadata={"doc": "gyro bias correlation time", "unit": "s", "min": 1.0}
    )
    gyro_turn_on_bias_sigma: float = field(
        default=0.0087, metadata={"doc": "gyro bias at switch-on (1 sigma)", "unit": "rad/s", "min": 0.0}
    )
    accel_noise_density: float = field(
        default=0.004, metadata={"doc": "accelerometer white noise", "unit": "m/s^2/sqrt(Hz)", "min": 0.0}
    )
    accel_bias_random_walk: float = field(
        default=0.006, metadata={"doc": "accelerometer bias diffusion", "unit": "m/s^3/sqrt(Hz)", "min": 0.0}
    )
    accel_bias_tau: float = field(
        default=300.0, metadata={"doc": "accelerometer bias correlation time", "unit": "s", "min": 1.0}
    )
    accel_turn_on_bias_sigma: float = field(
        default=0.1962, metadata={"doc": "accel bias at switch-on (1 sigma)", "unit": "m/s^2", "min": 0.0}
    )
    # AHRS attitude output (roll/pitch from gravity + gyro: bounded error; yaw from the gyro: drifts)
    attitude_sigma: float = field(
        default=math.radians(0.3),
        metadata={"doc": "roll/pitch error (1 sigma, Gauss-Markov)", "unit": "rad", "min": 0.0},
    )
    attitude_tau: float = field(
        default=5.0, metadata={"doc": "roll/pitch error correlation time", "unit": "s", "min": 0.01}
    )
    attitude_noise: float = field(
        default=math.radians(0.05),
        metadata={"doc": "roll/pitch/yaw white noise per sample", "unit": "rad", "min": 0.0},
    )
    yaw_drift_rate_sigma: float = field(
        default=math.radians(1.0) / 60.0,
        metadata={
            "doc": "yaw drift rate drawn at switch-on (1 sigma; 1 deg/min)",
            "unit": "rad/s",
            "min": 0.0,
        },
    )
    yaw_random_walk: float = field(
        default=math.radians(0.1),
        metadata={"doc": "yaw angle random walk", "unit": "rad/sqrt(s)", "min": 0.0},
    )


@dataclass
class SonarParams:
    """MaxBotix LV-MaxSonar-EZ4 (MB1040): 20 Hz, 0.15–6.45 m, 1 inch resolution, narrowest EZ beam."""

    rate: float = field(
        default=20.0, metadata={"doc": "reading rate", "unit": "Hz", "min": 0.1, "max": 1000.0}
    )
    min_range: float = field(
        default=0.1524, metadata={"doc": "closer targets read min_range (6 in)", "unit": "m", "min": 0.0}
    )
    max_range: float = field(
        default=6.45, metadata={"doc": "no echo reads max_range (254 in)", "unit": "m", "min": 0.1}
    )
    resolution: float = field(
        default=0.0254, metadata={"doc": "output quantum (1 in); 0 = none", "unit": "m", "min": 0.0}
    )
    sigma: float = field(
        default=0.01, metadata={"doc": "Gaussian range noise before quantisation", "unit": "m", "min": 0.0}
    )
    field_of_view: float = field(
        default=math.radians(20.0),
        metadata={
            "doc": "full cone angle; the nearest echo in the cone is read",
            "unit": "rad",
            "min": 0.0,
            "max": math.pi / 2,
        },
    )
    cone_rays: int = field(
        default=8, metadata={"doc": "rays on the cone's rim (plus the axis)", "min": 0, "max": 64}
    )
    side_echoes: bool = field(
        default=False,
        metadata={
            "doc": "vertical faces (a desk's side, a wall, a column) echo too, as if every surface scattered "
            "sound back; false: only horizontal surfaces do (a smooth face met at grazing incidence reflects "
            "the pulse away, specularly)",
        },
    )


@dataclass
class UwbParams:
    """Two-way-ranging UWB (DW1000-class): sigma 0.1 m in line of sight, positive bias through walls."""

    rate: float = field(
        default=10.0, metadata={"doc": "ranging cycle rate", "unit": "Hz", "min": 0.1, "max": 1000.0}
    )
    max_range: float = field(
        default=30.0, metadata={"doc": "anchors further away are not heard", "unit": "m", "min": 0.1}
    )
    sigma_los: float = field(
        default=0.1, metadata={"doc": "range noise in line of sight", "unit": "m", "min": 0.0}
    )
    sigma_nlos: float = field(
        default=0.3, metadata={"doc": "range noise when the line is blocked", "unit": "m", "min": 0.0}
    )
    nlos_bias_min: float = field(
        default=0.2, metadata={"doc": "NLOS bias, lower end of a uniform draw", "unit": "m", "min": 0.0}
    )
    nlos_bias_max: float = field(
        default=0.5, metadata={"doc": "NLOS bias, upper end", "unit": "m", "min": 0.0}
    )
    dropout: float = field(
        default=0.02, metadata={"doc": "probability a range is lost", "min": 0.0, "max": 1.0}
    )


@dataclass
class SensorsParams:
    """The sensors service: the map it loads is the stack's `map`; every model's noise below."""

    seed_offset: int = field(
        default=0, metadata={"doc": "added to the stack seed for this service's generator", "min": 0}
    )
    raycaster: str = field(
        default="numba", metadata={"doc": "ray-casting backend", "choices": ("numba", "pybullet")}
    )
    lidar: LidarParams = field(default_factory=LidarParams)
    imu: ImuParams = field(default_factory=ImuParams)
    sonar: SonarParams = field(default_factory=SonarParams)
    uwb: UwbParams = field(default_factory=UwbParams)
