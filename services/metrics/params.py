"""Parameters of the metrics service. The one place for their defaults (docs/metrics.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

from quadscout.common.grids import FREE_THRESHOLD, OCCUPIED_THRESHOLD


@dataclass
class MetricsParams:
    """How a run is measured: the thesis's metrics (§4.2.2) and ours (coverage, IoU, clearance, ...)."""

    # --- mission time (§4.2.2.3) ---
    takeoff_height: float = field(
        default=0.1,
        metadata={
            "doc": "take-off is the first truth sample this far above the resting height of the first sample",
            "unit": "m",
            "min": 0.01,
            "max": 2.0,
        },
    )
    landed_phases: tuple[str, ...] = field(
        default=("landed",),
        metadata={"doc": "mission/status phases (case-insensitive) that mean the mission has landed"},
    )

    explore_end_phases: tuple[str, ...] = field(
        default=("returning", "landing", "landed"),
        metadata={"doc": "mission/status phases (case-insensitive) that end the exploration: the first one "
                  "after take-off closes d_explore and t_explore"},
    )
    saturation_margin: float = field(
        default=0.01,
        metadata={
            "doc": "the coverage has saturated once it is within this (a fraction, absolute) of its value at "
            "the end of the exploration; explore_tail_fraction is the share of t_explore after that",
            "min": 0.0,
            "max": 1.0,
        },
    )

    # --- entropy (§4.2.2.4) ---
    entropy_bin_size: float = field(
        default=0.5,
        metadata={
            "doc": "side of a trajectory-histogram bin, over the map's bounding box",
            "unit": "m",
            "min": 0.05,
            "max": 10.0,
        },
    )
    entropy_hist3_bins: int = field(
        default=10,
        metadata={
            "doc": "bins per axis of the MATLAB hist3() default variant (over the trajectory's own extent)",
            "min": 2,
            "max": 1000,
        },
    )

    # --- coverage and map quality (ours) ---
    coverage_resolution: float = field(
        default=0.1,
        metadata={
            "doc": "cell size of the ground-truth grids (coverage, IoU, clearance)",
            "unit": "m",
            "min": 0.02,
            "max": 1.0,
        },
    )
    coverage_thresholds: tuple[float, ...] = field(
        default=(0.9, 0.95, 0.99),
        metadata={"doc": "coverage fractions whose first time and distance are reported"},
    )
    reachable_clearance: float = field(
        default=0.0,
        metadata={
            "doc": "ground-truth free cells closer than this to an obstacle are not counted as reachable",
            "unit": "m",
            "min": 0.0,
            "max": 2.0,
        },
    )
    truth_z: float = field(
        default=0.5,
        metadata={"doc": "height of the ground-truth occupancy slice", "unit": "m", "min": 0.0, "max": 10.0},
    )
    occupied_threshold: int = field(
        default=OCCUPIED_THRESHOLD,
        metadata={
            "doc": "map cells at or above this percent are occupied (map_server's default)",
            "min": 1,
            "max": 100,
        },
    )
    free_threshold: int = field(
        default=FREE_THRESHOLD,
        metadata={
            "doc": "map cells at or below this percent are free (map_server's default)",
            "min": 0,
            "max": 99,
        },
    )
    free_majority: float = field(
        default=0.5,
        metadata={
            "doc": "a truth cell is mapped free when more than this fraction of the map cells in it are free",
            "min": 0.0,
            "max": 0.99,
        },
    )
    iou_tolerance_cells: int = field(
        default=1,
        metadata={
            "doc": "occupied IoU counts a cell as matched within this many truth cells (8-neighbourhood)",
            "min": 0,
            "max": 10,
        },
    )

    # --- collisions, stops ---
    collision_merge_gap: float = field(
        default=0.0,
        metadata={
            "doc": "collision events closer in time than this count as one (0: every event counts)",
            "unit": "s",
            "min": 0.0,
            "max": 60.0,
        },
    )
    # the floor: a touch-down faster than a landing gear takes is an impact (issue 23: a 0.5 m/s "safe landing")
    safe_landing_speed: float = field(
        default=0.5,
        metadata={
            "doc": "a floor contact faster than this is a floor impact: a collision, and the mission fails",
            "unit": "m/s",
            "min": 0.0,
            "max": 10.0,
        },
    )
    safe_cut_height: float = field(
        default=0.05,
        metadata={
            "doc": "motors cut with the body more than this above its resting height are cut in the air: the "
            "mission fails",
            "unit": "m",
            "min": 0.0,
            "max": 5.0,
        },
    )
    rest_speed: float = field(
        default=0.05,
        metadata={"doc": "the vehicle is at rest while disarmed and slower than this", "unit": "m/s", "min": 0.0,
                  "max": 5.0},
    )
    rest_time: float = field(
        default=0.5,
        metadata={"doc": "after the mission has ended, the report waits until the vehicle has been at rest this "
                  "long (a fall after the end is still counted)", "unit": "s", "min": 0.0, "max": 60.0},
    )
    rest_timeout: float = field(
        default=10.0,
        metadata={"doc": "... or until this long after the mission ended, at rest or not (then the report says "
                  "so)", "unit": "s", "min": 0.0, "max": 600.0},
    )
    # The target-based vehicle slows to a hover at each point it visits for well under 2 s: at 0.1 m/s / 2 s
    # only the take-off hover counted, and the trajectory figure showed 1 stop for 30 visited points.
    stop_speed: float = field(
        default=0.15,
        metadata={
            "doc": "the vehicle is stopped while its horizontal speed is below this",
            "unit": "m/s",
            "min": 0.0,
            "max": 5.0,
        },
    )
    stop_min_duration: float = field(
        default=0.5,
        metadata={"doc": "a stop lasts at least this long", "unit": "s", "min": 0.0, "max": 600.0},
    )

    # --- localisation error ---
    max_truth_gap: float = field(
        default=0.25,
        metadata={
            "doc": "an estimate is compared only when the truth samples around its stamp are this close",
            "unit": "s",
            "min": 0.001,
            "max": 10.0,
        },
    )

    # --- the service (services/metrics/main.py) ---
    out_dir: str = field(
        default="",
        metadata={
            "doc": "run folder: report.json, figures and the final map are written here at the end "
            "('' = write nothing)"
        },
    )
    summary_period: float = field(
        default=1.0,
        metadata={"doc": "metrics/summary is published every this much sim time", "unit": "s",
                  "min": 0.05, "max": 600.0},
    )
    map_period: float = field(
        default=0.5,
        metadata={
            "doc": "map/grid is evaluated (coverage) at most this often; the newest grid waits for the "
            "next slot",
            "unit": "s",
            "min": 0.0,
            "max": 600.0,
        },
    )
    snapshot_period: float = field(
        default=5.0,
        metadata={"doc": "the accumulators are saved to the stack's state folder every this much sim time (a "
                         "restarted metrics service goes on from them; a kill loses at most this much truth, "
                         "bridged by a straight line); a snapshot at the end of map2 is 3.2 MB and ~65 ms",
                  "unit": "s", "min": 0.1, "max": 3600.0},
    )
    partial_report_period: float = field(
        default=20.0,
        metadata={"doc": "report.json is rewritten every this much sim time while the mission runs, marked "
                         "incomplete (run.complete false, run.written_on 'partial'), so a killed stack still "
                         "leaves a report (0: only at the end); a report of a whole map2 mission takes ~0.5 s, "
                         "so not much more often", "unit": "s", "min": 0.0, "max": 3600.0},
    )
    late_join: float = field(
        default=1.0,
        metadata={
            "doc": "a metrics process whose first truth sample is later than this joined mid-run (restart): "
            "its partial report never replaces one already written",
            "unit": "s",
            "min": 0.0,
        },
    )
