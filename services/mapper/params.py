"""Parameters of the mapper (Hector-style SLAM). The one place for their defaults."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class MapperParams:
    """Occupancy grid, scan matcher and scan filter of the mapper.

    Defaults are Hector SLAM's (Kohlbrecher et al. 2011, hector_mapping's launch defaults) where it has them;
    the others are documented in docs/mapper.md with the measurement that chose them.
    """

    # --- grid ---
    resolution: float = field(
        default=0.05, metadata={"doc": "cell size of the finest level", "unit": "m", "min": 0.01, "max": 1.0}
    )
    levels: int = field(
        default=3,
        metadata={
            "doc": "number of resolution levels (each twice the cell of the previous)",
            "min": 1,
            "max": 6,
        },
    )
    initial_size: float = field(
        default=20.0,
        metadata={
            "doc": "side of the grid at start; it grows as needed",
            "unit": "m",
            "min": 1.0,
            "max": 1000.0,
        },
    )
    grow_margin: float = field(
        default=5.0,
        metadata={
            "doc": "space added beyond a scan's end points when the grid grows",
            "unit": "m",
            "min": 0.5,
            "max": 100.0,
        },
    )
    max_size: float = field(
        default=400.0,
        metadata={"doc": "the grid never grows beyond this side", "unit": "m", "min": 5.0, "max": 5000.0},
    )
    p_occupied: float = field(
        default=0.9,
        metadata={"doc": "occupancy probability a hit adds (as log-odds)", "min": 0.5, "max": 0.99},
    )
    p_free: float = field(
        default=0.4,
        metadata={"doc": "occupancy probability a pass-through adds (as log-odds)", "min": 0.01, "max": 0.5},
    )
    log_odds_clamp: float = field(
        default=50.0, metadata={"doc": "log-odds are clamped to +-this", "min": 1.0, "max": 1000.0}
    )

    # --- map update policy ---
    update_distance: float = field(
        default=0.4,
        metadata={
            "doc": "map is updated after the pose moved this far since the last update",
            "unit": "m",
            "min": 0.0,
            "max": 10.0,
        },
    )
    update_angle: float = field(
        default=0.06, metadata={"doc": "... or turned this much", "unit": "rad", "min": 0.0, "max": 3.15}
    )

    # --- matcher ---
    iterations_coarse: int = field(
        default=3, metadata={"doc": "Gauss-Newton iterations on each coarser level", "min": 0, "max": 50}
    )
    iterations_fine: int = field(
        default=20, metadata={"doc": "Gauss-Newton iterations on the finest level", "min": 1, "max": 50}
    )
    max_step: float = field(
        default=0.5,
        metadata={
            "doc": "largest translation one Gauss-Newton step may take",
            "unit": "m",
            "min": 0.01,
            "max": 5.0,
        },
    )
    max_rot_step: float = field(
        default=0.2,
        metadata={
            "doc": "largest rotation one Gauss-Newton step may take",
            "unit": "rad",
            "min": 0.001,
            "max": 1.0,
        },
    )
    prior_weight_xy: float = field(
        default=0.0,
        metadata={
            "doc": "weight of the motion prior's translation per end point",
            "unit": "1/m^2",
            "min": 0.0,
            "max": 1e6,
        },
    )
    prior_weight_yaw: float = field(
        default=0.0,
        metadata={
            "doc": "weight of the motion prior's yaw per end point",
            "unit": "1/rad^2",
            "min": 0.0,
            "max": 1e6,
        },
    )
    min_beams: int = field(
        default=20,
        metadata={
            "doc": "fewer valid beams than this: the prior is returned with a large covariance",
            "min": 3,
            "max": 10000,
        },
    )
    cov_floor: float = field(
        default=1e-4,
        metadata={
            "doc": "floor of the residual variance used to scale the covariance",
            "min": 0.0,
            "max": 1.0,
        },
    )

    # --- a prior you don't have to trust (docs/mapper.md, "Robust prior") ---
    max_speed: float = field(
        default=3.0,
        metadata={"doc": "an odometry step faster than this is a jump, not motion (an indoor vehicle "
                         "carrying a laser scanner: a fast walk is 2 m/s)", "unit": "m/s", "min": 0.01,
                  "max": 100.0},
    )
    max_yaw_rate: float = field(
        default=3.14159,
        metadata={"doc": "a heading step faster than this (half a turn per second) is a jump",
                  "unit": "rad/s", "min": 0.01, "max": 100.0},
    )
    min_fit: float = field(
        default=0.5,
        metadata={"doc": "a match is poor when at most this fraction of the end points that land on cells the "
                         "map knows land on occupied ones (the majority rule); then the window is searched, and "
                         "a scan that still fits no better is not written into the map", "min": 0.0,
                  "max": 1.0},
    )
    min_fit_points: int = field(
        default=20,
        metadata={"doc": "the fit is judged only when at least this many end points land on known cells",
                  "min": 1, "max": 100000},
    )
    search_window_xy: float = field(
        default=1.0,
        metadata={"doc": "half-width of the correlative search's translation window", "unit": "m",
                  "min": 0.0, "max": 20.0},
    )
    search_window_yaw: float = field(
        default=1.5707963267948966,
        metadata={"doc": "half-width of the correlative search's yaw window (90 deg)", "unit": "rad",
                  "min": 0.0, "max": 3.1416},
    )

    trusted_window_xy: float = field(
        default=0.25,
        metadata={"doc": "the search window's translation half-width when the prior passed the stall/jump "
                         "checks: such odometry is off by what wheel slip gives in a scan, a few cm; a wider "
                         "window only adds wrong basins", "unit": "m", "min": 0.0, "max": 20.0},
    )
    trusted_window_yaw: float = field(
        default=0.2617993877991494,
        metadata={"doc": "... and its yaw half-width (15 deg)", "unit": "rad", "min": 0.0, "max": 3.1416},
    )

    # --- pose graph and loop closure (docs/mapper.md, "Loop closure") ---
    loop_closure: bool = field(
        default=True,
        metadata={"doc": "keep a pose graph over the map's keyframes (GTSAM iSAM2), close loops, rebuild the "
                         "map from the corrected poses"},
    )
    edge_sigma_xy: float = field(
        default=0.025,
        metadata={"doc": "std of a keyframe-to-keyframe (and loop) constraint's translation: half a cell of the "
                         "finest level, what a scan-to-map match is good to", "unit": "m", "min": 1e-4,
                  "max": 10.0},
    )
    edge_sigma_yaw: float = field(
        default=0.005,
        metadata={"doc": "std of a constraint's yaw: the turn that moves an end point 5 m out by half a cell",
                  "unit": "rad", "min": 1e-5, "max": 3.0},
    )
    loop_min_separation: float = field(
        default=10.0,
        metadata={"doc": "a loop is searched only between keyframes at least this far apart along the path "
                         "(closer ones are in the front end's map already)", "unit": "m", "min": 0.0,
                  "max": 1e4},
    )
    loop_search_radius: float = field(
        default=1.0,
        metadata={"doc": "old keyframes within this distance of the current estimate are loop candidates (the "
                         "loop window's half-width: a farther one's place is outside what the search covers)",
                  "unit": "m", "min": 0.0, "max": 100.0},
    )
    loop_submap_path: float = field(
        default=4.0,
        metadata={"doc": "the candidate's submap: the keyframes within this path length of it",
                  "unit": "m", "min": 0.0, "max": 1000.0},
    )
    loop_window_xy: float = field(
        default=1.0,
        metadata={"doc": "half-width of the loop search's translation window (the drift it can close)",
                  "unit": "m", "min": 0.0, "max": 20.0},
    )
    loop_window_yaw: float = field(
        default=0.5235987755982988,
        metadata={"doc": "half-width of the loop search's yaw window (30 deg)", "unit": "rad", "min": 0.0,
                  "max": 3.1416},
    )
    loop_min_fit: float = field(
        default=0.75,
        metadata={"doc": "a loop is accepted when this fraction of the end points on known cells of the "
                         "submap land on occupied ones: stricter than the front end's majority, since a false "
                         "loop bends the whole map", "min": 0.0, "max": 1.0},
    )
    loop_min_overlap: float = field(
        default=0.5,
        metadata={"doc": "... and at least this fraction of the scan's end points land on known cells of the "
                         "submap (less overlap verifies nothing)", "min": 0.0, "max": 1.0},
    )
    loop_min_conditioning: float = field(
        default=0.03,
        metadata={"doc": "... and its Hessian pins both horizontal directions: smallest over largest eigenvalue "
                         "of its x-y block at least this (a bare corridor's is ~0.01: the match slides along "
                         "it; a room's 0.3-1)",
                  "min": 0.0, "max": 1.0},
    )
    loop_every: int = field(
        default=2,
        metadata={"doc": "a loop search at every this many keyframes (each costs a submap and a wide search)",
                  "min": 1, "max": 1000},
    )

    # --- scan filter ---
    range_min: float = field(
        default=0.1, metadata={"doc": "shorter readings are dropped", "unit": "m", "min": 0.0, "max": 10.0}
    )
    range_max: float = field(
        default=30.0,
        metadata={"doc": "readings at or beyond this are no returns", "unit": "m", "min": 0.5, "max": 200.0},
    )
    sensor_height: float = field(
        default=0.5,
        metadata={
            "doc": "LIDAR height above the floor when the caller gives none",
            "unit": "m",
            "min": 0.0,
            "max": 100.0,
        },
    )
    floor_margin: float = field(
        default=0.15,
        metadata={
            "doc": "an end point lower than floor + this is a floor hit and is dropped",
            "unit": "m",
            "min": 0.0,
            "max": 5.0,
        },
    )
    wall_height: float = field(
        default=2.5,
        metadata={
            "doc": "an end point higher than this above the floor is dropped (over the walls)",
            "unit": "m",
            "min": 0.1,
            "max": 100.0,
        },
    )

    # --- the live service (services/mapper/main.py); the offline tools ignore these ---
    expected_beams: int = field(
        default=0,
        metadata={"doc": "beams per scan; 0 = fixed by the first valid scan", "min": 0, "max": 100000},
    )
    map_period: float = field(
        default=0.5,
        metadata={"doc": "map/grid is published every this much sim time", "unit": "s", "min": 0.01, "max": 60.0},
    )
    snapshot_period: float = field(
        default=5.0,
        metadata={"doc": "a snapshot is written every this much sim time", "unit": "s", "min": 0.1, "max": 3600.0},
    )
    snapshot_dir: str = field(
        default="",
        metadata={"doc": "snapshot folder; empty = this stack's state folder (stack.state_dir)/mapper"},
    )
    resume: bool = field(
        default=True,
        metadata={"doc": "reload the snapshot of the same run at start-up (false: always start afresh)"},
    )
    pose_cov_inflation: float = field(
        default=1.0,
        metadata={"doc": "slam/pose covariance = this x the matcher's + the floors below", "min": 1.0,
                  "max": 1e6},
    )
    pose_sigma_floor_xy: float = field(
        default=0.02,
        metadata={"doc": "std added in quadrature to slam/pose x and y", "unit": "m", "min": 0.0, "max": 10.0},
    )
    pose_sigma_floor_yaw: float = field(
        default=0.008726646259971648,  # 0.5 deg
        metadata={"doc": "std added in quadrature to slam/pose yaw", "unit": "rad", "min": 0.0, "max": 3.2},
    )
    max_prior_age: float = field(
        default=0.1,
        metadata={"doc": "a state/pose older than this at a scan's stamp is used but counted (stale_prior)",
                  "unit": "s", "min": 0.0, "max": 100.0},
    )
    correction_delay: float = field(
        default=5.0,
        metadata={"doc": "in lockstep, a pose-graph correction is applied this much sim time after its keyframe "
                         "(waiting for the worker if it is late), so a run repeats; free-running: as soon as "
                         "it is ready", "unit": "s", "min": 0.0, "max": 60.0},
    )
    map_start_sigma: float = field(
        default=0.05,
        metadata={"doc": "the map starts once state/pose's x/y std is below this (its first frame is the map's)",
                  "unit": "m", "min": 0.0, "max": 100.0},
    )
    map_start_wait: float = field(
        default=3.0,
        metadata={"doc": "and never before this long after the first state/pose: UWB fixes average out the "
                         "start error, which the map would otherwise keep for the whole run", "unit": "s",
                  "min": 0.0, "max": 600.0},
    )
    map_start_timeout: float = field(
        default=5.0,
        metadata={"doc": "... or this long after the first state/pose, whatever its std", "unit": "s",
                  "min": 0.0, "max": 600.0},
    )
