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
    ground_zaru: bool = field(default=True, metadata={"doc": "on the ground (standing where it was switched on, "
                              "or landed), while the sonar reads closer than its minimum, fuse 'yaw rate = 0' with "
                              "every IMU sample: the gyro bias is learnt before take-off", "unit": ""})
    # the body origin on its legs: the floor, the legs and the airframe's flex; well under the sonar's 1 inch
    ground_z_sigma: float = field(default=0.01, metadata={"doc": "on the ground the altitude is the vehicle's rest "
                                  "height ([vehicle] rest_height) within this", "unit": "m", "min": 1e-4, "max": 1.0})
    ground_vel_sigma: float = field(default=0.02, metadata={"doc": "on the ground the velocity is zero within "
                                    "this (zero velocity update)", "unit": "m/s", "min": 1e-4, "max": 1.0})
    ground_max_height: float = field(default=0.15, metadata={"doc": "a landing is taken only while the altitude "
                                     "estimate is less than this above the rest height (a table top under a "
                                     "vehicle in flight also reads too close)", "unit": "m", "min": 0.0, "max": 5.0})
    # the IMU at rest: its white noise is ~0.06 m/s^2 and 0.005 rad/s a sample; a hover moves more, a landing
    # comes to rest within a few hundredths of a second
    ground_max_accel: float = field(default=0.6, metadata={"doc": "the IMU is at rest while the (bias-corrected) "
                                    "acceleration stays below this", "unit": "m/s^2", "min": 0.0, "max": 20.0})
    ground_max_rate: float = field(default=0.1, metadata={"doc": "... and every angular rate below this",
                                   "unit": "rad/s", "min": 0.0, "max": 10.0})
    ground_confirm: float = field(default=0.3, metadata={"doc": "after a landing, the sonar must read too close "
                                  "and the IMU be at rest for this long before the vehicle counts as standing on "
                                  "the floor", "unit": "s", "min": 0.0, "max": 10.0})
    # lift-off: the hover thrust gives 0 m/s^2; a take-off accelerates at 1-2 m/s^2 within 50 ms
    takeoff_accel: float = field(default=0.5, metadata={"doc": "on the ground, an upward acceleration above "
                                 "this for takeoff_samples IMU samples in a row is a lift-off", "unit": "m/s^2",
                                 "min": 0.05, "max": 20.0})
    takeoff_samples: int = field(default=5, metadata={"doc": "see takeoff_accel", "unit": "", "min": 1,
                                 "max": 1000})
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
    # the ground-level track (docs/estimator.md, "Sonar"): what the vehicle's own motion does not explain
    sonar_step: float = field(default=0.08, metadata={"doc": "the smallest change of the surface under the "
                              "sonar taken for an edge (furniture): a change of the range the vehicle's own "
                              "integrated motion does not explain, beyond this and sonar_edge_sigma stds",
                              "unit": "m", "min": 0.01, "max": 2.0})
    sonar_edge_sigma: float = field(default=3.0, metadata={"doc": "see sonar_step: stds of the unexplained "
                                    "change when the surface has not changed (two samples' noise and the "
                                    "predicted motion's uncertainty)", "unit": "sigma", "min": 1.0, "max": 20.0})
    sonar_settle_sigma: float = field(default=2.5, metadata={"doc": "during a jump, the range has settled when "
                                      "two consecutive samples agree within this many stds", "unit": "sigma",
                                      "min": 0.5, "max": 20.0})
    sonar_settle_time: float = field(default=0.5, metadata={"doc": "a jump is decided at the latest this long "
                                     "after it began", "unit": "s", "min": 0.0, "max": 5.0})
    sonar_flat_time: float = field(default=0.5, metadata={"doc": "over something other than the floor, the "
                                   "sonar corrects the ground level alone until the surface has been flat for "
                                   "this long (the ground level within sonar_step / 2), and then the altitude "
                                   "too: while the cone slides over an edge, the altitude is left to the IMU "
                                   "and UWB", "unit": "s", "min": 0.0, "max": 10.0})
    sonar_reset_after: int = field(default=10, metadata={"doc": "after this many gated sonar samples in a row "
                                   "that agree with each other while the surface has not changed, the altitude "
                                   "(over the floor) or the ground level (over something) restarts from the sonar", "unit": "",
                                   "min": 1, "max": 1000})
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
