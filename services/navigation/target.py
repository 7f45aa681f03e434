"""Target-based navigation (thesis §3.4.3.3, Algorithms 4-8): open spaces, isFlyable, A*.

FindOpenSpaces (Alg. 5) scans the navigation grid for points whose cell and clearanceForOpenSpace
neighbourhood are free, at least minDiscoverDistance from every visited, to-be-visited (and dropped) point,
and still worth visiting. SelectNextDestination (Alg. 6) takes the nearest point and flies straight to it if
isFlyable (Alg. 8), otherwise SelectNextDestinationByAStar (Alg. 7) takes the point with the shortest A* path
(eq. 3.50) and follows the path, flying straight to the destination as soon as it is flyable (the shortcut).
The main loop (Alg. 4) re-examines the map each time a destination is reached, and is done when no point is
left to visit.

"Worth visiting" (our addition; the thesis keeps every open space): within worth_radius of the point there is
something still to see: a frontier cell (unknown, next to a free cell — unknown space behind a wall is not
next to a free cell, so it does not count) or a free cell not yet seen well (less than seen_well_fraction of
its mapper cells known). Without it, a 30 m LIDAR sees a room from its door, yet the vehicle would still tour
a 4 m lattice of points inside it; with it, a point whose surroundings are all seen is pruned from the list.

Everything here is pure: grids in, decisions out; no Zenoh. World frame (ENU) metres; poses (x, y, yaw).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from quadscout.common.grids import GridSpec
from quadscout.services.navigation import visibility
from quadscout.services.navigation.astar import astar, turning_points
from quadscout.services.navigation.navgrid import NavGrid, build_navgrid
from quadscout.services.navigation.params import TargetParams

REACHED = "DestinationReached"
NOT_REACHED = "DestinationNotReached"  # the flight controller's "accepted, on its way" (thesis Algorithm 2)
FAILED = frozenset({"DestinationFailed", "DestinationUnreachable", "Aborted"})

XY = tuple[float, float]


# ----------------------------------------------------------------------------------------------- grid queries


def disk_offsets(radius_cells: float) -> tuple[np.ndarray, np.ndarray]:
    """(dy, dx) of the cells whose centres are strictly closer than radius_cells to the centre cell."""
    r = int(math.ceil(radius_cells))
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    inside = dx * dx + dy * dy < radius_cells * radius_cells
    return dy[inside], dx[inside]


def to_see(nav: NavGrid, seen_well_fraction: float) -> np.ndarray:
    """Cells with something still to see: unknown cells and free cells not yet seen well (known fraction <
    seen_well_fraction)."""
    return nav.unknown | (nav.free & (nav.known_fraction < seen_well_fraction))


def information_gain(nav: NavGrid, radius: float, seen_well_fraction: float,
                     candidates: np.ndarray | None = None) -> np.ndarray:
    """Expected information of a viewpoint at each candidate cell (default: every free cell): the cells still
    to see within `radius` m that are in its line of sight (visibility.expected_information: an unknown cell
    counts 1, a free one not seen well 1 − its known fraction). A wall in between hides what is behind it,
    however close. Cells with nothing to see within the radius are skipped (0)."""
    r = radius / nav.spec.resolution
    if r <= 0:
        return np.zeros(nav.spec.shape)
    cand = nav.free if candidates is None else candidates
    dy, dx = disk_offsets(r + 0.5)
    R = int(math.ceil(r + 0.5))
    kernel = np.zeros((2 * R + 1, 2 * R + 1))
    kernel[dy + R, dx + R] = 1.0
    near = ndimage.convolve(to_see(nav, seen_well_fraction).astype(float), kernel, mode="constant", cval=0.0)
    return visibility.expected_information(nav, radius, seen_well_fraction, cand & (near > 0))


def worth_threshold(nav: NavGrid, params: TargetParams) -> float:
    """The least expected information (cells) that makes a place worth a visit: min_worth_cells, or
    min_worth_fraction of the free cells mapped so far if that is more (0 when min_worth_cells is 0: the
    thesis's every-open-space rule). Relative, because what is worth a trip depends on the building: a point
    that would add a hundredth of what is known is not (docs/navigation.md, "Stop when the map is done")."""
    if params.min_worth_cells <= 0:
        return 0.0
    return max(float(params.min_worth_cells), params.min_worth_fraction * float(np.count_nonzero(nav.free)))


def find_open_spaces(
    nav: NavGrid,
    params: TargetParams,
    visited: list[XY],
    to_visit: list[XY],
    dropped: list[XY] = (),
    gain: np.ndarray | None = None,
) -> list[XY]:
    """Algorithm 5: the new points to add to PointsToBeVisited (world x, y of cell centres), row by row.

    A point qualifies if its cell and every cell within clearance_for_open_space are free, it is worth visiting
    (information gain >= worth_threshold, when min_worth_cells > 0), and no visited, to-be-visited, dropped or
    already added point makes it redundant. A point makes the cells redundant that are closer than
    min_discover_distance and in its line of sight (a point on the far side of a wall sees none of what this
    one sees), except, under the worth rule, a cell that would see worth_threshold of what is still to see
    where the point cannot: round a corner, into the dead end beside a corridor. The thesis's rule (distance
    alone) let a point at a corridor's bend stand for the side passage it cannot see into, and exploring
    ended with a maze's other half unseen.
    """
    spec = nav.spec
    worth = np.ones(spec.shape, dtype=bool)
    threshold = None
    if params.min_worth_cells > 0:
        if gain is None:
            gain = information_gain(nav, params.worth_radius, params.seen_well_fraction)
        threshold = worth_threshold(nav, params)
        worth = gain >= threshold
    # the thesis's clearance first; then, for what is left, smaller ones (corridors narrower than the square)
    low = min(params.min_clearance_for_open_space, params.clearance_for_open_space)
    levels = []
    for a in range(params.clearance_for_open_space, low - 1, -1):
        candidate = nav.all_free_within(a) & worth
        if a < params.clearance_for_open_space:  # relaxed: only where the vehicle keeps its safety radius
            candidate &= nav.clearance_m() >= params.safety_radius - 1e-9
        levels.append(candidate)
    redundancy = _Redundancy(nav, params, threshold, np.logical_or.reduce(levels))
    for x, y in (*visited, *to_visit, *dropped):
        redundancy.block_near(x, y)
    blocked = redundancy.blocked
    added: list[XY] = []
    for candidate in levels:
        iy_all, ix_all = np.nonzero(candidate & ~blocked)  # row-major: "each grid point"
        if params.open_space_order == "information" and gain is not None and iy_all.size:
            # the most informative first (stable: row-major among equals), so that a point stands where it
            # sees most, not at the first qualifying cell of the scan (the south-west edge of an open area)
            order = np.argsort(-gain[iy_all, ix_all], kind="stable")
            iy_all, ix_all = iy_all[order], ix_all[order]
        for iy, ix in zip(iy_all, ix_all, strict=True):
            if blocked[iy, ix]:
                continue
            x, y = nav.centre_of(int(ix), int(iy))
            added.append((x, y))
            redundancy.block_near(x, y)
    return added


class _Redundancy:
    """The cells that some point already stands for (find_open_spaces): `blocked`, grown by block_near."""

    def __init__(self, nav: NavGrid, params: TargetParams, threshold: float | None,
                 candidates: np.ndarray) -> None:
        self.nav, self.params, self.threshold, self.candidates = nav, params, threshold, candidates
        self.classes = visibility.cell_classes(nav)
        self.blocked = np.zeros(nav.spec.shape, dtype=bool)

    def block_near(self, x: float, y: float) -> None:
        """Block the cells closer than min_discover_distance to the point (x, y) that are in its line of sight,
        but (with a threshold) not the candidates that would see at least the threshold of what is still to see
        where the point cannot (their own information, what is outside the point's line of sight)."""
        nav, p = self.nav, self.params
        d, res = p.min_discover_distance, nav.spec.resolution
        near = np.zeros_like(self.blocked)
        _mark_disk(near, nav.spec, x, y, d)
        near &= visibility.visible_within(nav, x, y, d + res, self.classes)
        if self.threshold is not None:
            maybe = near & self.candidates & ~self.blocked
            if maybe.any():
                # what the point sees: every cell a candidate within d could see within worth_radius
                seen = visibility.visible_within(nav, x, y, d + p.worth_radius + res, self.classes)
                own = visibility.expected_information(nav, p.worth_radius, p.seen_well_fraction, maybe,
                                                      self.classes, excluding=seen)
                near &= own < self.threshold
        self.blocked |= near


def _mark_disk(blocked: np.ndarray, spec: GridSpec, x: float, y: float, radius: float) -> None:
    """Block the cells whose centres are strictly closer than `radius` (m) to the world point (x, y): a point
    exactly min_discover_distance away is allowed."""
    r = int(math.ceil(radius / spec.resolution)) + 1
    cx, cy = spec.world_to_cell(x, y)
    ix0, ix1 = max(int(cx) - r, 0), min(int(cx) + r + 1, spec.width)
    iy0, iy1 = max(int(cy) - r, 0), min(int(cy) + r + 1, spec.height)
    if ix0 >= ix1 or iy0 >= iy1:
        return
    wx, wy = spec.cell_to_world(np.arange(ix0, ix1), np.arange(iy0, iy1))
    d2 = (wx[None, :] - x) ** 2 + (wy[:, None] - y) ** 2
    blocked[iy0:iy1, ix0:ix1] |= d2 < radius * radius - 1e-9


def is_flyable(nav: NavGrid, start: XY, end: XY, passable: np.ndarray, step: float = 1.0) -> bool:
    """Algorithm 8: the straight line start -> end, sampled every `step` metres and at `end`, has every sample
    in a passable cell (free, with clearance_for_flight around it; `passable` = nav.passable(clearance)).

    The start itself is not tested: it is where the vehicle already is (it may be closer to a wall than the
    clearance). A sample outside the grid is not flyable.
    """
    length = math.hypot(end[0] - start[0], end[1] - start[1])
    n = max(1, int(math.ceil(length / step)))
    t = np.minimum(np.arange(1, n + 1) * step, length) / length if length > 0 else np.ones(1)
    xs = start[0] + t * (end[0] - start[0])
    ys = start[1] + t * (end[1] - start[1])
    ix, iy = nav.spec.world_to_cell(xs, ys)
    if not np.all(nav.spec.contains(ix, iy)):
        return False
    return bool(np.all(passable[iy, ix]))


def nearest_passable(passable: np.ndarray, cell: tuple[int, int], radius: int) -> tuple[int, int] | None:
    """The passable cell nearest to `cell` (itself if passable) within a (2r+1)^2 square, or None."""
    h, w = passable.shape
    x, y = cell
    if 0 <= x < w and 0 <= y < h and passable[y, x]:
        return cell
    x0, x1, y0, y1 = max(x - radius, 0), min(x + radius + 1, w), max(y - radius, 0), min(y + radius + 1, h)
    if x0 >= x1 or y0 >= y1:
        return None
    iy, ix = np.nonzero(passable[y0:y1, x0:x1])
    if ix.size == 0:
        return None
    d2 = (ix + x0 - x) ** 2 + (iy + y0 - y) ** 2
    k = int(np.argmin(d2))
    return int(ix[k] + x0), int(iy[k] + y0)


def flyable_step(params: TargetParams, clearance: int, resolution: float) -> float:
    """isFlyable's sampling step (m). With the thesis's clearance (2 cells) the samples' clearance squares
    overlap at 1 m; with less clearance (relaxed A*) the step shrinks so that no wall slips between samples."""
    return min(params.flyable_step, max(clearance, 0.25) * resolution)


@dataclass(frozen=True)
class Level:
    """One grid A* may search: where the vehicle may be, the per-cell step cost (None: path length only), the
    isFlyable sampling step (m) for straight lines on it, and its name ("clearance 2", "0.55 m")."""

    passable: np.ndarray
    cost: np.ndarray | None
    step: float
    name: str


def clearance_levels(nav: NavGrid, params: TargetParams, *, every_step: bool = False,
                     passable: Callable[[int], np.ndarray] | None = None) -> list[Level]:
    """The grids A* searches, in order, for a planner with `params` (clearance_for_flight c): the one
    relaxed-clearance ladder of every A* leg and of the way home.

    First the thesis's: cells with clearance c (a (2c+1)^2 square free). Then, where that finds no path (a
    corridor, door or gap between pillars narrower than the square), less clearance: every clearance
    c-1 … 1 when `every_step` (the way home), and last the metric level: every free cell (clearance 0, the
    thesis's rule at its least) whose centre is at least safety_radius from the nearest occupied mapper cell
    (NavGrid.clearance_m), each
    step costing 1 + relax_penalty * (metres of clearance missing from the full (c + ½) cells, per cell),
    so the path may pass the narrow part but keeps as far from walls as the space allows elsewhere. Below the
    safety radius the flight controller's stopping-distance limit would hold the vehicle anyway.
    `passable(k)` is the passable grid at clearance k (default nav.passable(k, unknown_is_flyable))."""
    p = params
    res = nav.spec.resolution
    if passable is None:
        def passable(k: int) -> np.ndarray:
            return nav.passable(k, p.unknown_is_flyable)
    c = p.clearance_for_flight
    out = [Level(passable(c), None, flyable_step(p, c, res), f"clearance {c}")]
    if c == 0:
        return out
    if every_step:
        out += [Level(passable(k), None, flyable_step(p, k, res), f"clearance {k}") for k in range(c - 1, 0, -1)]
    clear = nav.clearance_m()
    full = (c + 0.5) * res
    cost = 1.0 + p.relax_penalty * np.clip(full - clear, 0.0, None) / res
    where = passable(0) & (clear >= p.safety_radius - 1e-9)  # a free cell (or unknown, if flyable) ...
    out.append(Level(where, cost, flyable_step(p, 0, res), f"{p.safety_radius:g} m"))
    return out


def path_waypoints(nav: NavGrid, cells: list[tuple[int, int]], start: tuple[int, int], xy: XY) -> list[XY]:
    """An A* path as the flight controller's waypoints (world, m): its turning points (the same path); the
    start cell is kept when the vehicle at `xy` stands outside it (it began from the nearest passable cell)."""
    out = turning_points(cells)
    if start != nav.cell_of(*xy):
        out = [start, *[c for c in out if c != start]]
    return [nav.centre_of(*c) for c in out]


def plan_home(params: TargetParams, nav: NavGrid, xy: XY, home: XY,
              tolerance: float = 0.3) -> list[XY] | None:
    """Waypoints (world, m) from xy to home: straight if isFlyable, else A*, at the clearance levels of
    clearance_levels(every_step=True) in turn (narrow doors). None if there is no path at any level.
    Closer than `tolerance` (m), the way home is home itself."""
    p = params
    if math.dist(xy, home) < tolerance:
        return [home]
    for level in clearance_levels(nav, p, every_step=True):
        passable = level.passable
        if is_flyable(nav, xy, home, passable, level.step):
            return [home]
        start = nearest_passable(passable, nav.cell_of(*xy), p.start_search_radius)
        goal = nearest_passable(passable, nav.cell_of(*home), p.start_search_radius + 2)
        if start is None or goal is None:
            continue
        found = astar(passable, start, goal, p.astar_diagonal, math.inf, level.cost)
        if found is None:
            continue
        wps = path_waypoints(nav, found[0], start, xy) or [home]
        wps[-1] = home
        return wps
    return None


# ------------------------------------------------------------------------------------------------ the planner


@dataclass
class Point:
    """A point to be visited, with its failed tries."""

    xy: XY
    tries: int = 0
    last_try: float = -math.inf  # sim time (s) of the last try counted as failed for want of a path


@dataclass
class Goal:
    """A destination for the flight controller: waypoints in the world frame (m), the last = destination."""

    id: int
    destination: XY
    waypoints: list[XY]
    mode: str  # "straight" (isFlyable), "astar", "shortcut" (Alg. 7: straight once flyable), "replan"
    path_length: float  # m, along the waypoints from the pose when issued
    issued: float | None = None  # sim time (s)
    deadline: float | None = None  # sim time (s) after which the goal counts as a failed try


@dataclass
class PlannerStatus:
    """What nav/status carries."""

    state: str  # "waiting" (no map yet / nothing reachable now), "exploring", "done"
    visited: int = 0
    to_visit: int = 0
    dropped: int = 0
    pruned: int = 0  # points removed because no longer worth visiting (or no longer open space)
    goals: int = 0  # goals issued so far
    reason: str = ""


@dataclass
class Decision:
    """The result of one update: `action` is "goal" (publish `goal` on nav/goal), "continue" (keep flying the
    current goal, or keep hovering while waiting), "wait" (no goal possible right now: hover) or "done"."""

    action: str
    goal: Goal | None
    status: PlannerStatus
    reason: str = ""


@dataclass
class _State:
    visited: list[XY] = field(default_factory=list)
    to_visit: list[Point] = field(default_factory=list)
    dropped: list[tuple[XY, str]] = field(default_factory=list)
    pruned: int = 0
    goals: int = 0
    started: bool = False
    done_reason: str = ""


class TargetNavigator:
    """The thesis's Navigation Controller (Algorithm 4) as a state machine driven by the service main.

    Call `update` on every new map (map/grid, 2 Hz) with the map, and on every flight/status change with
    grid_spec=occupancy=None (the last map is reused). It returns a Decision; on "goal" the main publishes the
    goal on nav/goal; on "done" the main publishes nav/status with state "done" (and stops calling, or keeps
    getting "done"). `status()` is nav/status at any time.

    Goals end by flight status: "DestinationReached" (the final destination: added to AlreadyVisitedPoints, as
    Alg. 4), one of FAILED (a failed try), or by the goal timeout (needs `stamp`). "DestinationNotReached" is
    the flight controller's acknowledgement that it is flying (Alg. 2) and changes nothing. A status whose
    goal_id is not the current goal's id is stale and ignored (pass goal_id=None if flight/status does not
    carry it).
    """

    name = "target"

    def __init__(self, params: TargetParams | None = None) -> None:
        self.params = params if params is not None else TargetParams()
        self.nav: NavGrid | None = None
        self.goal: Goal | None = None
        self.s = _State()
        self._passable: dict[int, np.ndarray] = {}
        self._gain: np.ndarray | None = None
        self._next_id = 1

    # -------------------------------------------------------------------------------------------- public API

    @property
    def visited(self) -> list[XY]:
        return list(self.s.visited)

    @property
    def to_visit(self) -> list[XY]:
        return [p.xy for p in self.s.to_visit]

    @property
    def dropped(self) -> list[tuple[XY, str]]:
        return list(self.s.dropped)

    def status(self) -> PlannerStatus:
        s = self.s
        if s.done_reason:
            state = "done"
        elif self.goal is not None:
            state = "exploring"
        else:
            state = "waiting"
        return PlannerStatus(
            state, len(s.visited), len(s.to_visit), len(s.dropped), s.pruned, s.goals, s.done_reason
        )

    def update(
        self,
        grid_spec: GridSpec | None,
        occupancy: np.ndarray | None,
        pose: tuple[float, float, float],
        flight_status: str | None = None,
        stamp: float | None = None,
        goal_id: int | None = None,
    ) -> Decision:
        """One step of Algorithm 4.

        grid_spec, occupancy: the mapper's grid (int8, (height, width), -1 unknown, 0-100), or None for no new
        map. pose: the vehicle's (x, y, yaw) in the world frame (m, rad). flight_status: the flight
        controller's latest event ("DestinationReached", "DestinationNotReached", one of FAILED) or None.
        stamp: sim time (s), for the goal timeout and the retry interval; None disables both. goal_id: the id
        of the goal flight_status is about, or None for the current goal.
        """
        new_map = grid_spec is not None and occupancy is not None
        if new_map:
            self._set_map(grid_spec, occupancy)
        if self.s.done_reason:
            return Decision("done", None, self.status(), self.s.done_reason)
        if self.nav is None:
            return Decision("wait", None, self.status(), "no map yet")
        xy = (float(pose[0]), float(pose[1]))
        if not self.s.started:  # the start is the first visited point: the vehicle has seen around it
            self.s.started = True
            self.s.visited.append(xy)

        if (
            self.goal is not None
            and flight_status is not None
            and (goal_id is None or goal_id == self.goal.id)
        ):
            if flight_status == REACHED:
                self._reached(self.goal)
            elif flight_status in FAILED:
                self._failed(self.goal.destination, f"flight: {flight_status}", stamp, count_always=True)
        if (
            self.goal is not None
            and stamp is not None
            and self.goal.deadline is not None
            and stamp > self.goal.deadline
        ):
            self._failed(self.goal.destination, "goal timeout", stamp, count_always=True)

        if self.goal is not None:
            if new_map:
                d = self._in_flight(xy, stamp)
                if d is not None:
                    return d
            return Decision("continue", None, self.status())
        return self._plan(xy, stamp)

    # ---------------------------------------------------------------------------------------------- internals

    def _set_map(self, grid_spec: GridSpec, occupancy: np.ndarray) -> None:
        p = self.params
        self.nav = build_navgrid(
            grid_spec,
            occupancy,
            p.map_resolution,
            p.occupied_threshold,
            p.free_threshold,
            p.min_occupied_cells,
            p.min_free_fraction,
        )
        self._passable = {}
        self._gain = None

    def passable(self, clearance: int | None = None) -> np.ndarray:
        """Where the vehicle may be on the current navigation grid, with `clearance` cells (default
        clearance_for_flight); cached per map."""
        c = self.params.clearance_for_flight if clearance is None else clearance
        if c not in self._passable:
            self._passable[c] = self.nav.passable(c, self.params.unknown_is_flyable)
        return self._passable[c]

    def gain(self) -> np.ndarray:
        if self._gain is None:
            self._gain = information_gain(self.nav, self.params.worth_radius, self.params.seen_well_fraction)
        return self._gain

    def flyable(self, a: XY, b: XY, clearance: int | None = None) -> bool:
        """isFlyable on the current map, at `clearance` cells (default clearance_for_flight)."""
        c = self.params.clearance_for_flight if clearance is None else clearance
        return is_flyable(self.nav, a, b, self.passable(c), flyable_step(self.params, c, self.nav.spec.resolution))

    def _find_point(self, xy: XY) -> Point | None:
        for p in self.s.to_visit:
            if p.xy == xy:
                return p
        return None

    def _reached(self, goal: Goal) -> None:
        self.s.visited.append(goal.destination)  # Alg. 4: add current destination to AlreadyVisitedPoints
        self.s.to_visit = [p for p in self.s.to_visit if p.xy != goal.destination]
        self.goal = None

    def _failed(self, xy: XY, reason: str, stamp: float | None, count_always: bool = False) -> None:
        """Count a failed try on point xy; drop it after max_tries. No-path tries count at most every
        retry_interval (the map must have had time to change); flight failures always count."""
        if self.goal is not None and self.goal.destination == xy:
            self.goal = None
        p = self._find_point(xy)
        if p is None:
            return
        if not count_always and stamp is not None and stamp - p.last_try < self.params.retry_interval:
            return
        p.tries += 1
        p.last_try = stamp if stamp is not None else p.last_try
        if p.tries >= self.params.max_tries:
            self.s.to_visit.remove(p)
            self.s.dropped.append((p.xy, f"{reason} ({p.tries} tries)"))

    def _refresh_points(self) -> None:
        """FindOpenSpaces, after pruning the points no longer open space or no longer worth visiting."""
        p = self.params
        nav = self.nav
        low = min(p.min_clearance_for_open_space, p.clearance_for_open_space)
        open_space = nav.all_free_within(p.clearance_for_open_space)
        if low < p.clearance_for_open_space:  # as find_open_spaces: relaxed points keep the safety radius
            open_space = open_space | (nav.all_free_within(low)
                                       & (nav.clearance_m() >= p.safety_radius - 1e-9))
        worth = (self.gain() >= worth_threshold(nav, p) if p.min_worth_cells > 0
                 else np.ones(nav.spec.shape, bool))
        keep = []
        for pt in self.s.to_visit:
            ix, iy = nav.cell_of(*pt.xy)
            inside = 0 <= ix < nav.spec.width and 0 <= iy < nav.spec.height
            if inside and open_space[iy, ix] and worth[iy, ix]:
                keep.append(pt)
            else:
                self.s.pruned += 1
        self.s.to_visit = keep
        new = find_open_spaces(
            nav, p, self.s.visited, self.to_visit, [d[0] for d in self.s.dropped], self.gain()
        )
        self.s.to_visit.extend(Point(xy) for xy in new)

    def _plan(self, xy: XY, stamp: float | None) -> Decision:
        """Alg. 4's body after a destination is reached (or at the start, or after a failure)."""
        self._refresh_points()
        if self.s.to_visit:
            goal = self._select(xy, stamp)
            if goal is not None:
                return self._issue(goal, stamp)
        if not self.s.to_visit:  # nothing left, or the last points were just dropped
            self.s.done_reason = (
                f"no point left to visit: {len(self.s.visited)} visited, {len(self.s.dropped)} dropped"
            )
            return Decision("done", None, self.status(), self.s.done_reason)
        return Decision("wait", None, self.status(), "no reachable point to visit now")

    def _issue(self, goal: Goal, stamp: float | None) -> Decision:
        goal.issued = stamp
        if stamp is not None:
            goal.deadline = (
                stamp + self.params.goal_timeout_min + goal.path_length / self.params.goal_timeout_speed
            )
        self.goal = goal
        self.s.goals += 1
        return Decision("goal", goal, self.status(), goal.mode)

    def _new_goal(self, dest: XY, waypoints: list[XY], mode: str, start: XY) -> Goal:
        length, prev = 0.0, start
        for w in waypoints:
            length += math.hypot(w[0] - prev[0], w[1] - prev[1])
            prev = w
        gid = self._next_id
        self._next_id += 1
        return Goal(gid, dest, waypoints, mode, length)

    def _select(self, xy: XY, stamp: float | None) -> Goal | None:
        """Algorithm 6, SelectNextDestination."""
        pts = self.s.to_visit
        d = [math.hypot(p.xy[0] - xy[0], p.xy[1] - xy[1]) for p in pts]
        nearest = pts[int(np.argmin(d))]
        if self.flyable(xy, nearest.xy):
            return self._new_goal(nearest.xy, [nearest.xy], "straight", xy)
        return self._select_by_astar(xy, stamp)

    def _levels(self) -> list[Level]:
        """The grids A* searches for a destination (clearance_levels; only the thesis's clearance unless
        astar_relax_clearance)."""
        levels = clearance_levels(self.nav, self.params, passable=self.passable)
        return levels if self.params.astar_relax_clearance else levels[:1]

    def _select_by_astar(self, xy: XY, stamp: float | None) -> Goal | None:
        """Algorithm 7: the point with the least-cost A* path, and that path as waypoints. Points without a
        path (at any allowed clearance) get a failed try."""
        nav, p = self.nav, self.params
        for level in self._levels():
            passable, cost = level.passable, level.cost
            start = nearest_passable(passable, nav.cell_of(*xy), p.start_search_radius)
            if start is None:
                continue
            # with no corner cutting, 8-connected paths join exactly the 4-connected components
            labels, _ = ndimage.label(passable)
            comp = labels[start[1], start[0]]
            cands = []
            for pt in self.s.to_visit:
                cell = nav.cell_of(*pt.xy)
                if nav.spec.contains(*cell) and labels[cell[1], cell[0]] == comp:
                    cands.append((math.hypot(cell[0] - start[0], cell[1] - start[1]), pt, cell))
            best = None
            for lower, pt, cell in sorted(cands, key=lambda t: t[0]):
                if best is not None and lower >= best[0]:
                    break  # air distance bounds the path length: no farther point can beat the best
                found = astar(passable, start, cell, p.astar_diagonal, best[0] if best else math.inf, cost)
                if found is not None and (best is None or found[1] < best[0]):
                    best = (found[1], pt, found[0])
            if best is not None:
                waypoints = path_waypoints(nav, best[2], start, xy)
                waypoints[-1] = best[1].xy
                return self._new_goal(best[1].xy, waypoints, "astar", xy)
        for pt in list(self.s.to_visit):
            self._failed(pt.xy, "no path", stamp)
        return None

    def _in_flight(self, xy: XY, stamp: float | None) -> Decision | None:
        """On a new map while a goal is flown: Algorithm 7's shortcut. A new goal, or None to continue."""
        g = self.goal
        ix, iy = self.nav.cell_of(*g.destination)
        if not (self.nav.spec.contains(ix, iy) and self.nav.free[iy, ix]):
            # robustness (not in the thesis): the destination turned out not to be free; never fly into it
            self._failed(g.destination, "destination not free", stamp, count_always=True)
            self.goal = None
            return self._plan(xy, stamp)
        if g.mode == "astar" and self.params.shortcut and self.flyable(xy, g.destination):
            ng = self._new_goal(g.destination, [g.destination], "shortcut", xy)
            return self._issue(ng, stamp)
        return None
