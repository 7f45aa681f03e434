"""Parameters of the estimator (the one place for their defaults).

Noise densities are continuous-time: a white noise of density ``d`` sampled at rate ``f`` has a per-sample
standard deviation ``d * sqrt(f)``. They should match the IMU model in ``services/sensors/params.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class EstimatorParams:
    # --- UWB ---------------------------------------------------------------------------------------------
    uwb_mode: str = field(
        default="ranges",
        metadata={"doc": "how UWB is fused: 'ranges' = each range its own EKF update (Crazyflie-style), "
                  "'trilateration' = weighted least-squares fix (thesis eq. 3.43) fused as a position",
                  "choices": ("ranges", "trilateration")},
    )
    uwb_sigma: float = field(default=0.10, metadata={"doc": "UWB range noise std at zero distance",
                                                     "unit": "m", "min": 0.001, "max": 5.0})
    uwb_sigma_per_m: float = field(default=0.0, metadata={"doc": "UWB range noise growth with distance: "
                                   "sigma_i = sqrt(uwb_sigma^2 + (uwb_sigma_per_m*d_i)^2)",
                                   "unit": "m/m", "min": 0.0, "max": 1.0})
    uwb_max_range: float = field(default=50.0, metadata={"doc": "ranges beyond this are rejected as bad",
                                                         "unit": "m", "min": 1.0, "max": 1000.0})
    uwb_nlos_gate: float = field(default=2.4, metadata={"doc": "NLOS test: a range longer than predicted by "
                                 "more than this many innovation stds is not used (NLOS only lengthens "
                                 "ranges); in trilateration mode the fix drops the most positive residual "
                                 "first. 0 = symmetric Mahalanobis gate only", "unit": "sigma",
                                 "min": 0.0, "max": 10.0})
    uwb_nlos_window: int = field(default=10, metadata={"doc": "NLOS test: number of an anchor's latest range "
                                 "innovations whose spread is tested", "unit": "", "min": 2, "max": 1000})
    uwb_nlos_std: float = field(default=1.8, metadata={"doc": "NLOS test: an anchor whose latest normalised "
                                "innovations y/sqrt(S) spread (sample std) more than this is taken for NLOS "
                                "and its ranges are not used; 0 = off", "unit": "sigma", "min": 0.0, "max": 100.0})
    trilat_weight_power: float = field(default=1.0, metadata={"doc": "trilateration weight w_i = 1/d_i^p "
                                       "(thesis 4.1.2.4: nearer anchors are trusted more)",
                                       "unit": "", "min": 0.0, "max": 4.0})
    trilat_iterations: int = field(default=8, metadata={"doc": "Gauss-Newton iterations of the fix",
                                                        "unit": "", "min": 1, "max": 50})
    trilat_fix_z: bool = field(default=True, metadata={"doc": "solve the fix in 2D with z taken from the "
                               "altitude estimate (anchors near one plane leave z poorly determined)"})
    trilat_residual_prob: float = field(default=0.999, metadata={"doc": "chi-square probability of the fix's "
                                        "own residual test; with >= 4 ranges the worst range is dropped "
                                        "while it fails", "unit": "", "min": 0.5, "max": 0.999999})
    init_max_pos_sigma: float = field(default=0.5, metadata={"doc": "a fix is good enough to start the "
                                      "filter when its horizontal std is below this", "unit": "m",
                                      "min": 0.01, "max": 10.0})
    # --- IMU ----------------------------------------------------------------------------------------------
    accel_noise_density: float = field(default=0.004, metadata={"doc": "accelerometer white noise density",
                                       "unit": "m/s^2/sqrt(Hz)", "min": 1e-5, "max": 10.0})
    accel_unmodelled_density: float = field(default=0.055, metadata={
                                            "doc": "extra horizontal acceleration noise density for the AHRS "
                                            "roll/pitch error (g * tilt error) and vibration",
                                            "unit": "m/s^2/sqrt(Hz)", "min": 0.0, "max": 10.0})
    gyro_noise_density: float = field(default=3.4e-4, metadata={"doc": "gyro white noise density",
                                      "unit": "rad/s/sqrt(Hz)", "min": 1e-6, "max": 1.0})
    accel_bias_rw: float = field(default=0.006, metadata={"doc": "accelerometer bias random walk",
                                 "unit": "m/s^3/sqrt(Hz)", "min": 0.0, "max": 1.0})
    gyro_bias_rw: float = field(default=3.9e-5, metadata={"doc": "gyro-z bias random walk",
                                "unit": "rad/s^2/sqrt(Hz)", "min": 0.0, "max": 1.0})
    imu_max_dt: float = field(default=0.1, metadata={"doc": "longest IMU interval integrated in one step; "
                              "a longer gap is integrated as this long (and counted)", "unit": "s",
                              "min": 0.001, "max": 1.0})
    imu_max_accel: float = field(default=160.0, metadata={"doc": "a specific-force component beyond this "
                                 "is a bad sample (16 g)", "unit": "m/s^2", "min": 10.0, "max": 1000.0})
    imu_max_rate: float = field(default=35.0, metadata={"doc": "an angular-rate component beyond this is a bad "
                                "sample (2000 deg/s)", "unit": "rad/s", "min": 1.0, "max": 100.0})
    imu_max_jump: float = field(default=5.0, metadata={"doc": "an IMU stamp this far ahead of the last one is "
                                "rejected (a corrupt stamp must not poison the time base)", "unit": "s",
                                "min": 0.1, "max": 3600.0})
    imu_resync_after: int = field(default=200, metadata={"doc": "after this many consecutive IMU samples "
                                  "rejected for their stamp, the next one starts a new time base",
                                  "unit": "", "min": 1, "max": 100000})
    # --- initial uncertainty ---------------------------------------------------------------------------
    init_vel_sigma: float = field(default=0.5, metadata={"doc": "initial velocity std", "unit": "m/s",
                                                          "min": 0.0, "max": 10.0})
    init_z_sigma: float = field(default=0.3, metadata={"doc": "initial altitude std when neither the sonar "
                                "nor the fix gives z", "unit": "m", "min": 0.0, "max": 10.0})
    init_altitude: float = field(default=0.0, metadata={"doc": "initial altitude if no sonar yet",
                                                         "unit": "m", "min": -10.0, "max": 100.0})
    # the simulated AHRS (sensors.imu) is referenced to the world at switch-on to its white noise (0.05 deg);
    # a real autopilot's heading against the anchors' frame needs more (configs/real_mavlink.toml)
    init_yaw_sigma: float = field(default=0.02, metadata={"doc": "initial yaw std: how far the AHRS yaw may be "
                                  "from the world's at switch-on (yaw and the AHRS offset start from it)",
                                  "unit": "rad", "min": 0.0, "max": 3.2})
    init_accel_bias_sigma: float = field(default=0.2, metadata={"doc": "initial accelerometer bias std",
                                         "unit": "m/s^2", "min": 0.0, "max": 5.0})
    init_gyro_bias_sigma: float = field(default=0.01, metadata={"doc": "initial gyro-z bias std",
                                        "unit": "rad/s", "min": 0.0, "max": 1.0})
    # --- on the ground ------------------------------------------------------------------------------------
    ground_zaru: bool = field(default=True, metadata={"doc": "until the sonar first measures a range, while it "
                              "reads closer than its minimum (standing where it was switched on), fuse 'yaw rate = "
                              "0' with every IMU sample: the gyro bias is learnt before take-off", "unit": ""})
    ground_hold: float = field(default=0.15, metadata={"doc": "how long after a too-close sonar reading the "
                               "vehicle still counts as on the ground (the sonar's period, and a margin)",
                               "unit": "s", "min": 0.0, "max": 5.0})
    # --- AHRS yaw ----------------------------------------------------------------------------------------
    ahrs_yaw_every: int = field(default=20, metadata={"doc": "fuse the AHRS yaw with every n-th IMU sample "
                                "(0: never; yaw then comes from the gyro, UWB and slam/pose only)", "unit": "",
                                "min": 0, "max": 10000})
    ahrs_yaw_noise: float = field(default=0.0035, metadata={"doc": "white noise of one AHRS yaw sample",
                                  "unit": "rad", "min": 1e-5, "max": 1.0})
    # the sensors' AHRS: 0.1 deg/sqrt(s) walk plus a 1 deg/min drift rate, matched over the first minute; once
    # slam/pose holds yaw the offset is observed all the time and this matters little
    ahrs_offset_rw: float = field(default=0.002, metadata={"doc": "random walk of the AHRS yaw's offset from "
                                  "the world yaw (its drift)",
                                  "unit": "rad/sqrt(s)", "min": 0.0, "max": 1.0})
    ahrs_reference_after: int = field(default=50, metadata={"doc": "after this many AHRS yaw samples gated in a "
                                      "row the AHRS was re-referenced: its offset starts again from the estimate",
                                      "unit": "", "min": 1, "max": 100000})
    # --- sonar -----------------------------------------------------------------------------------------
    sonar_sigma: float = field(default=0.02, metadata={"doc": "sonar range noise std", "unit": "m",
                                                       "min": 0.001, "max": 1.0})
    sonar_min_range: float = field(default=0.15, metadata={"doc": "shorter sonar ranges are rejected",
                                                           "unit": "m", "min": 0.0, "max": 1.0})
    sonar_max_range: float = field(default=6.0, metadata={"doc": "longer sonar ranges are rejected",
                                                          "unit": "m", "min": 0.1, "max": 30.0})
    sonar_max_tilt: float = field(default=0.5, metadata={"doc": "no sonar update beyond this tilt",
                                                          "unit": "rad", "min": 0.0, "max": 1.5})
    sonar_step: float = field(default=0.10, metadata={"doc": "a sonar innovation larger than this (and "
                              "failing the gate) is a candidate step in the ground (obstacle edge)",
                              "unit": "m", "min": 0.01, "max": 2.0})
    sonar_step_confirm: int = field(default=3, metadata={"doc": "consecutive samples that must agree on the "
                                    "new ground level before the sonar is re-referenced to it",
                                    "unit": "", "min": 1, "max": 50})
    # --- slam/pose -------------------------------------------------------------------------------------
    slam_max_latency: float = field(default=0.3, metadata={"doc": "an older slam/pose (relative to the last "
                                    "IMU stamp) is rejected", "unit": "s", "min": 0.0, "max": 5.0})
    # --- gating ----------------------------------------------------------------------------------------
    gate_prob: float = field(default=0.997, metadata={"doc": "Mahalanobis gate: a measurement whose "
                             "innovation d^2 exceeds chi2.ppf(gate_prob, dof) is rejected",
                             "unit": "", "min": 0.5, "max": 0.9999999})
    uwb_reset_after: int = field(default=20, metadata={"doc": "after this many consecutive UWB epochs with "
                                 "everything gated, the position is re-initialised from a good fix",
                                 "unit": "", "min": 1, "max": 1000})
    # --- output ----------------------------------------------------------------------------------------
    pose_rate: float = field(default=50.0, metadata={"doc": "state/pose rate: the first accepted IMU sample at "
                             "or after each multiple of 1/pose_rate s is published (the filter still predicts "
                             "with every sample). 50 Hz is flight's control rate, so flight sees the same pose "
                             "at each tick as at 200 Hz; every state/pose costs each of its four readers a "
                             "receive and a decode (docs/benchmarks.md). 0 = every IMU sample",
                             "unit": "Hz", "min": 0.0, "max": 10000.0})
