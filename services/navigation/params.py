"""Parameters of the navigation service: one dataclass per algorithm, and the top-level NavigationParams.

Defaults are the thesis's values where it has them (§3.4.3.3: mapResolution 0.5 m, clearanceForFlight 2,
clearanceForOpenSpace 2, minDiscoverDistance 4 m). Each field's metadata carries the doc, unit and bounds the
config loader validates against.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from quadscout.common.grids import FREE_THRESHOLD, OCCUPIED_THRESHOLD

ALGORITHMS = ("target", "frontier", "tour", "wall", "opening")


@dataclass
class TargetParams:
    """The thesis's target-based navigation (§3.4.3.3, Algorithms 4-8)."""

    # --- the navigation grid (derived from the mapper's 0.05 m occupancy grid) ---
    map_resolution: float = field(
        default=0.5,
        metadata={
            "doc": "navigation grid cell size (thesis mapResolution); rounded to a whole number of mapper "
            "cells",
            "unit": "m",
            "min": 0.05,
            "max": 5.0,
        },
    )
    occupied_threshold: int = field(
        default=OCCUPIED_THRESHOLD,
        metadata={
            "doc": "a mapper cell at or above this occupancy (percent) is occupied",
            "min": 1,
            "max": 100,
        },
    )
    free_threshold: int = field(
        default=FREE_THRESHOLD,
        metadata={
            "doc": "a mapper cell at or below this occupancy (percent) is known free",
            "min": 0,
            "max": 99,
        },
    )
    min_occupied_cells: int = field(
        default=1,
        metadata={
            "doc": "a navigation cell is occupied if at least this many of its mapper cells are occupied",
            "min": 1,
            "max": 10000,
        },
    )
    min_free_fraction: float = field(
        default=0.5,
        metadata={
            "doc": "a navigation cell (none occupied) is free if at least this fraction of its mapper "
            "cells is known free",
            "min": 0.01,
            "max": 1.0,
        },
    )
    # --- FindOpenSpaces (Algorithm 5) ---
    clearance_for_open_space: int = field(
        default=2,
        metadata={
            "doc": "open-space point: every cell within this many cells (a (2a+1)^2 square) must be free",
            "unit": "cells",
            "min": 0,
            "max": 20,
        },
    )
    min_clearance_for_open_space: int = field(
        default=0,
        metadata={
            "doc": "where no point has the full clearance (narrow corridors), accept points down to this "
            "clearance; = clearance_for_open_space is the thesis's rule",
            "unit": "cells",
            "min": 0,
            "max": 20,
        },
    )
    open_space_order: str = field(
        default="rows",
        metadata={
            "doc": "the order FindOpenSpaces takes the grid's cells in: 'rows' (the thesis's scan, row by "
            "row) or 'information' (the most expected information first, so points stand where they see most)",
            "choices": ("rows", "information"),
        },
    )
    min_discover_distance: float = field(
        default=4.0,
        metadata={
            "doc": "a new point is at least this far from every visited, to-be-visited and dropped point",
            "unit": "m",
            "min": 0.1,
            "max": 100.0,
        },
    )
    worth_radius: float = field(
        default=4.0,
        metadata={
            "doc": "a point's expected information counts what it has in its line of sight within this "
            "radius (unknown cells and free cells not yet seen well)",
            "unit": "m",
            "min": 0.0,
            "max": 100.0,
        },
    )
    min_worth_cells: int = field(
        default=8,
        metadata={
            "doc": "a point is worth visiting if it has at least this much still to see within worth_radius "
            "and in its line of sight (cells, an unknown one counting 1, a free one not seen well what is "
            "unknown of it; 8 cells = 2 m² at 0.5 m); 0 keeps every open space (the thesis's rule)",
            "min": 0,
            "max": 100000,
        },
    )
    min_worth_fraction: float = field(
        default=0.015,
        metadata={
            "doc": "... or this fraction of the free cells mapped so far, if more: a place that would add "
            "less than that to the map is not worth the trip",
            "min": 0.0,
            "max": 1.0,
        },
    )
    seen_well_fraction: float = field(
        default=0.9,
        metadata={
            "doc": "a free navigation cell with less than this fraction of its mapper cells known is 'not "
            "yet seen well'",
            "min": 0.0,
            "max": 1.0,
        },
    )
    # --- isFlyable (Algorithm 8) and A* (Algorithm 7, eq. 3.50) ---
    clearance_for_flight: int = field(
        default=2,
        metadata={
            "doc": "a flight sample / A* cell needs no occupied cell within this many cells ((2c+1)^2 "
            "square)",
            "unit": "cells",
            "min": 0,
            "max": 20,
        },
    )
    flyable_step: float = field(
        default=1.0,
        metadata={
            "doc": "isFlyable samples the straight line at this interval (and at both ends)",
            "unit": "m",
            "min": 0.05,
            "max": 10.0,
        },
    )
    unknown_is_flyable: bool = field(
        default=False,
        metadata={
            "doc": "let flight samples and A* cells be unknown (thesis: only 'not occupied'); "
            "False needs them known free"
        },
    )
    astar_diagonal: bool = field(
        default=True,
        metadata={
            "doc": "A* moves to the 8 neighbours (diagonals only when both side cells are passable) "
            "or only the 4"
        },
    )
    astar_relax_clearance: bool = field(
        default=True,
        metadata={
            "doc": "if no path exists with clearance_for_flight, retry A* with one cell less, "
            "down to 0 (narrow doors)"
        },
    )
    safety_radius: float = field(
        default=0.55,
        metadata={
            "doc": "the least clearance a relaxed path keeps (cell centre to the nearest occupied mapper cell "
            "or unknown space): the flight controller's stopping-distance disc (flight.vehicle_radius + "
            "flight.safety_margin, 0.5 m) plus 5 cm; below it flight would hold the vehicle short anyway",
            "unit": "m",
            "min": 0.0,
            "max": 5.0,
        },
    )
    relax_penalty: float = field(
        default=2.0,
        metadata={
            "doc": "relaxed A*: extra cost per metre per cell of clearance missing (keeps paths centred)",
            "min": 0.0,
            "max": 100.0,
        },
    )
    shortcut: bool = field(
        default=True,
        metadata={
            "doc": "Algorithm 7's shortcut: on an A* path, fly straight once the final destination is flyable"
        },
    )
    # --- bounding the mission ---
    max_tries: int = field(
        default=3,
        metadata={
            "doc": "a point is dropped after this many failed tries (no path, flight failure, goal timeout)",
            "min": 1,
            "max": 100,
        },
    )
    retry_interval: float = field(
        default=2.0,
        metadata={
            "doc": "a point found without a path is tried again at most this often",
            "unit": "s",
            "min": 0.0,
            "max": 600.0,
        },
    )
    goal_timeout_min: float = field(
        default=60.0,
        metadata={
            "doc": "a goal not reached after goal_timeout_min + path length / goal_timeout_speed counts "
            "as a failed try",
            "unit": "s",
            "min": 1.0,
            "max": 100000.0,
        },
    )
    goal_timeout_speed: float = field(
        default=0.1,
        metadata={
            "doc": "slowest expected mean speed along a path, for the goal timeout",
            "unit": "m/s",
            "min": 0.001,
            "max": 100.0,
        },
    )
    start_search_radius: int = field(
        default=3,
        metadata={
            "doc": "if the vehicle's own cell is not passable, A* starts from the nearest passable cell "
            "within this many cells",
            "unit": "cells",
            "min": 0,
            "max": 50,
        },
    )


@dataclass
class FrontierParams(TargetParams):
    """Our better planner: the target planner's grid and open spaces, chosen by information gain over travel
    cost, with smoothed paths, replanning when the path becomes blocked, and points passed on the way marked
    visited."""

    gain_weight: float = field(
        default=1.0,
        metadata={
            "doc": "utility = gain_weight * gain (cells to see) * exp(-cost_decay * path length)",
            "min": 0.0,
            "max": 1000.0,
        },
    )
    cost_decay: float = field(
        default=0.15,
        metadata={"doc": "how fast a far point loses utility", "unit": "1/m", "min": 0.0, "max": 10.0},
    )
    smooth_path: bool = field(
        default=True,
        metadata={
            "doc": "shorten A* paths: keep a waypoint only where the straight line to the next one "
            "is not flyable"
        },
    )
    replan_when_blocked: bool = field(
        default=True,
        metadata={
            "doc": "on every new map, replan if the rest of the path is no longer flyable or the goal "
            "no longer worth visiting"
        },
    )
    pass_visit_radius: float = field(
        default=1.0,
        metadata={
            "doc": "to-be-visited points this close to the vehicle on the way count as visited",
            "unit": "m",
            "min": 0.0,
            "max": 10.0,
        },
    )


@dataclass
class TourParams(TargetParams):
    """`tour` (services/navigation/tour.py, after FUEL, Zhou et al. 2021): frontier clusters, viewpoints by
    expected information, an asymmetric TSP over them, local refinement; the target planner's grid, clearance
    ladder, tries and termination rule (min_worth_cells within worth_radius)."""

    cluster_size: float = field(
        default=4.0,
        metadata={"doc": "a frontier cluster wider than this is split along its principal axis", "unit": "m",
                  "min": 0.5, "max": 100.0},
    )
    view_radius: float = field(
        default=6.0,
        metadata={"doc": "a viewpoint counts the cluster cells in its line of sight within this", "unit": "m",
                  "min": 0.5, "max": 30.0},
    )
    viewpoint_stride: int = field(
        default=2,
        metadata={"doc": "candidate viewpoints on every this-many-th navigation cell each way (2: a 1 m "
                  "lattice at 0.5 m): neighbouring cells see almost the same, and it bounds the ray casting",
                  "min": 1, "max": 10},
    )
    max_viewpoints: int = field(
        default=30,
        metadata={"doc": "the tour visits at most this many viewpoints (the most informative): it bounds the "
                  "TSP's cost", "min": 1, "max": 500},
    )
    order: str = field(
        default="information",
        metadata={"doc": "the tour's order: 'distance' (the asymmetric TSP's shortest path, as FUEL) or "
                  "'information' (that path improved for the information-weighted distance at which each "
                  "viewpoint is reached: the most to see, the sooner)", "choices": ("distance", "information")},
    )
    yaw_cost: float = field(
        default=0.5,
        metadata={"doc": "the tour's first leg costs this per radian the vehicle must turn to set off (the "
                  "asymmetric TSP's motion-consistency term)", "unit": "m/rad", "min": 0.0, "max": 100.0},
    )
    refine_depth: int = field(
        default=3,
        metadata={"doc": "local refinement: the viewpoints of this many clusters at the head of the tour are "
                  "chosen again to shorten the path through them", "min": 0, "max": 10},
    )
    refine_candidates: int = field(
        default=5,
        metadata={"doc": "local refinement: candidates per cluster (those seeing >= half of its best)",
                  "min": 1, "max": 50},
    )


@dataclass
class WallParams:
    """Left-wall following (thesis §3.4.3.1, Table 3.1, Algorithm 1, eq. 3.44). Thesis values: 10° beams,
    1.5 m front threshold, 1 m altitude; the rest is ours (the thesis gives no value)."""

    altitude: float = field(
        default=1.0, metadata={"doc": "flight altitude (thesis 1 m)", "unit": "m", "min": 0.2, "max": 10.0}
    )
    side_beam_offset: float = field(
        default=10.0,
        metadata={
            "doc": "Range1 / Range2 at 90° ± this (Range1 behind, Range2 ahead of the left normal)",
            "unit": "deg",
            "min": 1.0,
            "max": 45.0,
        },
    )
    beam_half_width: float = field(
        default=1.0,
        metadata={
            "doc": "each Range is the median of the valid beams within ± this of its angle",
            "unit": "deg",
            "min": 0.0,
            "max": 10.0,
        },
    )
    front_threshold: float = field(
        default=1.5,
        metadata={
            "doc": "Range3 (straight ahead) below this: a wall ahead, stop and turn 90° right (thesis 1.5 m)",
            "unit": "m",
            "min": 0.3,
            "max": 10.0,
        },
    )
    k_yaw: float = field(
        default=1.0,
        metadata={
            "doc": "eq. 3.44 gain: yaw rate = k_yaw (Range2 - Range1)",
            "unit": "rad/s/m",
            "min": 0.0,
            "max": 20.0,
        },
    )
    forward_speed: float = field(
        default=0.5,
        metadata={"doc": "constant forward speed while following", "unit": "m/s", "min": 0.05, "max": 3.0},
    )
    wall_distance: float = field(
        default=1.0,
        metadata={
            "doc": "distance to the left wall held by the sideways velocity (ours)",
            "unit": "m",
            "min": 0.3,
            "max": 5.0,
        },
    )
    k_distance: float = field(
        default=0.5,
        metadata={
            "doc": "sideways velocity gain on the wall-distance error (ours)",
            "unit": "1/s",
            "min": 0.0,
            "max": 5.0,
        },
    )
    max_side_speed: float = field(
        default=0.3, metadata={"doc": "|sideways velocity| limit", "unit": "m/s", "min": 0.0, "max": 2.0}
    )
    left_detect_distance: float = field(
        default=2.0,
        metadata={
            "doc": "a wall is detected on the left (Table 3.1 'Left' = 1) when its distance is below this",
            "unit": "m",
            "min": 0.3,
            "max": 20.0,
        },
    )
    lost_wall_speed: float = field(
        default=0.3,
        metadata={
            "doc": "forward speed while turning counter-clockwise to find the lost wall",
            "unit": "m/s",
            "min": 0.0,
            "max": 2.0,
        },
    )
    turn_rate: float = field(
        default=0.6,
        metadata={"doc": "|yaw rate| limit of the turns", "unit": "rad/s", "min": 0.05, "max": 3.0},
    )
    turn_tolerance: float = field(
        default=0.06,
        metadata={
            "doc": "the 90° turn ends within this of its heading",
            "unit": "rad",
            "min": 0.005,
            "max": 0.5,
        },
    )
    k_avoid: float = field(
        default=0.0005,
        metadata={
            "doc": "eq. 3.49 avoidance gain per beam (the 'avoidance velocity' added to the forward one)",
            "unit": "m²/s",
            "min": 0.0,
            "max": 1.0,
        },
    )
    avoid_distance: float = field(
        default=0.8,
        metadata={
            "doc": "only beams shorter than this contribute avoidance",
            "unit": "m",
            "min": 0.0,
            "max": 30.0,
        },
    )
    # --- ending (ours: the thesis does not say when it stops) ---
    lap_radius: float = field(
        default=1.0,
        metadata={
            "doc": "lap done when back within this of a point of its trail ...",
            "unit": "m",
            "min": 0.1,
            "max": 10.0,
        },
    )
    seek_parallel_tolerance: float = field(
        default=0.3,
        metadata={
            "doc": "a seeking vehicle takes a wall on the left only if |Range2 - Range1| is below this",
            "unit": "m",
            "min": 0.01,
            "max": 5.0,
        },
    )
    trail_spacing: float = field(
        default=0.5,
        metadata={"doc": "a trail point every this far, for the lap rule", "unit": "m", "min": 0.05,
                  "max": 10.0},
    )
    max_islands: int = field(
        default=3,
        metadata={"doc": "counter-clockwise laps (round obstacles) left before it gives up", "min": 0,
                  "max": 100},
    )
    escape_half_width: float = field(
        default=6.0,
        metadata={"doc": "leaving an island: a direction needs escape_min_range within ± this", "unit": "deg",
                  "min": 0.5, "max": 45.0},
    )
    escape_min_range: float = field(
        default=3.0,
        metadata={"doc": "leaving an island: least free range around the direction taken", "unit": "m",
                  "min": 0.5, "max": 30.0},
    )
    lap_min_distance: float = field(
        default=8.0,
        metadata={
            "doc": "... after travelling at least this far ...",
            "unit": "m",
            "min": 0.0,
            "max": 10000.0,
        },
    )
    lap_min_heading_change: float = field(
        default=300.0,
        metadata={
            "doc": "... and turning (net, clockwise) at least this much since that point",
            "unit": "deg",
            "min": 0.0,
            "max": 3600.0,
        },
    )
    time_limit: float = field(
        default=1500.0, metadata={"doc": "ends (failed) after this long", "unit": "s", "min": 1.0, "max": 1e6}
    )
    stuck_window: float = field(
        default=30.0,
        metadata={
            "doc": "ends (stuck) if it moved less than stuck_distance in this long",
            "unit": "s",
            "min": 1.0,
            "max": 1e5,
        },
    )
    stuck_distance: float = field(
        default=0.3, metadata={"doc": "see stuck_window", "unit": "m", "min": 0.0, "max": 100.0}
    )


@dataclass
class OpeningParams:
    """Opening detection with potential-field avoidance (thesis §3.4.3.2, eqs. 3.45-3.49). Thesis values:
    target 10° past the corner at the mean of the two ranges; gains and ending are ours (none given)."""

    altitude: float = field(
        default=1.0, metadata={"doc": "flight altitude", "unit": "m", "min": 0.2, "max": 10.0}
    )
    min_ratio: float = field(
        default=1.5,
        metadata={
            "doc": "eq. 3.45: an opening needs consecutive ranges in at least this ratio",
            "min": 1.01,
            "max": 100.0,
        },
    )
    target_angle_offset: float = field(
        default=10.0,
        metadata={
            "doc": "target direction this far past the corner, into the opening (thesis 10°)",
            "unit": "deg",
            "min": 0.0,
            "max": 45.0,
        },
    )
    max_target_distance: float = field(
        default=8.0,
        metadata={
            "doc": "target distance cap (a no-return far side would put it 15 m out)",
            "unit": "m",
            "min": 0.5,
            "max": 30.0,
        },
    )
    target_clearance: float = field(
        default=0.8,
        metadata={
            "doc": "target kept this much short of the range measured in its direction",
            "unit": "m",
            "min": 0.0,
            "max": 5.0,
        },
    )
    k0: float = field(default=0.1, metadata={"doc": "eq. 3.48 K0", "unit": "m/s", "min": 0.0, "max": 2.0})
    kp: float = field(
        default=0.3, metadata={"doc": "eq. 3.48 Kp", "unit": "m^(2/3)/s", "min": 0.0, "max": 5.0}
    )
    max_forward_speed: float = field(
        default=0.7, metadata={"doc": "forward speed cap", "unit": "m/s", "min": 0.05, "max": 3.0}
    )
    k_avoid: float = field(
        default=0.001, metadata={"doc": "eq. 3.49 gain K per beam", "unit": "m²/s", "min": 0.0, "max": 1.0}
    )
    avoid_distance: float = field(
        default=1.2,
        metadata={
            "doc": "only beams shorter than this contribute avoidance (ours: far walls would push too)",
            "unit": "m",
            "min": 0.0,
            "max": 30.0,
        },
    )
    max_avoid_speed: float = field(
        default=0.6, metadata={"doc": "|avoidance velocity| cap", "unit": "m/s", "min": 0.0, "max": 3.0}
    )
    target_tolerance: float = field(
        default=0.6, metadata={"doc": "target reached within this", "unit": "m", "min": 0.1, "max": 5.0}
    )
    replan_period: float = field(
        default=15.0,
        metadata={
            "doc": "a new opening is chosen at least this often",
            "unit": "s",
            "min": 0.5,
            "max": 1000.0,
        },
    )
    recent_targets: int = field(
        default=3,
        metadata={
            "doc": "skip openings whose target is near one of the last this-many targets (ours; 0 = thesis)",
            "min": 0,
            "max": 100,
        },
    )
    visited_radius: float = field(
        default=1.5,
        metadata={"doc": "'near' for recent_targets and revisit_limit", "unit": "m", "min": 0.1, "max": 20.0},
    )
    revisit_limit: int = field(
        default=4,
        metadata={
            "doc": "ends (done) after this many targets in a row near earlier targets: nothing new",
            "min": 1,
            "max": 1000,
        },
    )
    max_targets: int = field(
        default=60, metadata={"doc": "ends (done) after this many targets", "min": 1, "max": 100000}
    )
    time_limit: float = field(
        default=900.0, metadata={"doc": "ends (failed) after this long", "unit": "s", "min": 1.0, "max": 1e6}
    )
    stuck_window: float = field(
        default=20.0,
        metadata={
            "doc": "ends (stuck) if it moved less than stuck_distance in this long",
            "unit": "s",
            "min": 1.0,
            "max": 1e5,
        },
    )
    stuck_distance: float = field(
        default=0.3, metadata={"doc": "see stuck_window", "unit": "m", "min": 0.0, "max": 100.0}
    )


@dataclass
class NavigationParams:
    """The navigation service: which algorithm, and each algorithm's parameters."""

    algorithm: str = field(default="target", metadata={"doc": "navigation algorithm", "choices": ALGORITHMS})
    target: TargetParams = field(default_factory=TargetParams)
    frontier: FrontierParams = field(default_factory=FrontierParams)
    tour: TourParams = field(default_factory=TourParams)
    wall: WallParams = field(default_factory=WallParams)
    opening: OpeningParams = field(default_factory=OpeningParams)
