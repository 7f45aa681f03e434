"""`tour`: frontier clusters, viewpoints by expected information, a global tour by an asymmetric TSP.

After FUEL (Zhou et al., "FUEL: Fast UAV Exploration using Incremental Frontier Structure and Hierarchical
Planning", IEEE RA-L 2021), on the navigation grid of the target planner (same cells, clearance ladder,
isFlyable, bounded tries and the same termination rule):

1. Frontier cells: cells still to see (unknown, or free but not seen well) next to a free cell. They are
   grouped into clusters (8-connected), and a cluster wider than cluster_size is split in two along its
   principal axis, again and again (FUEL's PCA split), so that one viewpoint can see one cluster.
2. Viewpoints: the cells the vehicle may stop at (FindOpenSpaces' clearance rules: the full open-space
   square, or the relaxed one with the safety radius) within view_radius of a frontier cell and reachable
   now. For each, in one ray-cast pass (visibility.cluster_views): its expected information within
   worth_radius (the target planner's measure) and how many cells of each cluster are in its line of sight
   within view_radius. A cluster's candidates are those that see at least half as many of its cells as its
   best one; of them, the one with the most expected information is its viewpoint.
3. Termination (the same rule as target): a cluster whose viewpoint's expected information is below
   target.worth_threshold is not worth a visit; the exploration is done when no cluster is.
4. The global tour: an open asymmetric travelling-salesman path from the vehicle over the clusters'
   viewpoints (at most max_viewpoints, the most informative), on path lengths along the clearance ladder's
   costs (one many-source Dijkstra), the first leg costing yaw_cost per radian the vehicle must turn to
   set off towards it (the asymmetry: FUEL's motion-consistency cost). OR-Tools' routing local search
   (no metaheuristic, no time limit: the same inputs give the same tour, and it is bounded, ~5-25 ms for
   30 nodes); exact by enumeration for up to 7 viewpoints.
5. Local refinement: for the first refine_depth clusters of the tour, the viewpoint is chosen again among each
   cluster's candidates (its refine_candidates most informative) to minimise the path through them and on
   to the next viewpoint of the tour (a small dynamic programme).
6. Flying: the path to the first refined viewpoint, shortened by line of sight (as frontier). On every new
   map the goal is checked: if its viewpoint no longer has enough to see, or the rest of its path is
   blocked, the tour is planned again on the new map at once; when it is reached, likewise. Each plan
   re-clusters the grown map's frontier, so the tour follows the map as it grows.

Failures (no path, flight failure, goal timeout) count against the cell of the viewpoint; after max_tries the
cell is dropped and no viewpoint is chosen within min_discover_distance / 2 of it again.

Pure: grids in, decisions out; world frame (ENU) metres.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit
from ortools.constraint_solver import pywrapcp, routing_enums_pb2
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra as csgraph_dijkstra

from quadscout.services.navigation import visibility
from quadscout.services.navigation.astar import grid_graph
from quadscout.services.navigation.params import TourParams
from quadscout.services.navigation.target import (
    XY,
    Decision,
    Goal,
    Level,
    Point,
    TargetNavigator,
    is_flyable,
    nearest_passable,
    to_see,
    worth_threshold,
)

MAX_REPLANS = 8  # per goal, then the goal's viewpoint gets a failed try


def split_cluster(cells: np.ndarray, max_size: float) -> list[np.ndarray]:
    """Split a cluster (cells (n, 2) of x, y in metres) recursively along its principal axis at the mean
    until every part fits in a circle of diameter max_size. Returns index arrays into `cells`."""
    out = []
    if len(cells) and np.hypot(*(cells.max(axis=0) - cells.min(axis=0))) <= max_size:
        return [np.arange(len(cells))]  # fits: its bounding box's diagonal does
    todo = [np.arange(len(cells))]
    while todo:
        idx = todo.pop()
        pts = cells[idx]
        c = pts.mean(axis=0)
        if len(idx) < 2 or 2.0 * np.max(np.hypot(*(pts - c).T)) <= max_size:
            out.append(idx)
            continue
        cov = np.cov((pts - c).T)
        axis = np.linalg.eigh(cov)[1][:, -1]
        side = (pts - c) @ axis >= 0
        if side.all() or not side.any():
            out.append(idx)
            continue
        todo += [idx[side], idx[~side]]
    return out


def open_tsp(C: np.ndarray, time_limit: float | None = None) -> list[int]:
    """An open path 0 → … over every node of the cost matrix C (asymmetric, m; inf or huge: no way): the order
    of 1..n-1. Exact for up to 8 nodes; above, OR-Tools' routing from its cheapest-arc first solution,
    deterministic, or with `time_limit` (s) improved by guided local search for that long (the oracle: better
    tours, at the price of a result that depends on the machine's speed)."""
    n = C.shape[0]
    if n <= 1:
        return []
    if n <= 8:
        best, order = math.inf, []
        for perm in itertools.permutations(range(1, n)):
            c = C[0, perm[0]] + sum(C[perm[i], perm[i + 1]] for i in range(len(perm) - 1))
            if c < best:
                best, order = c, list(perm)
        return order
    big = 10**9
    M = np.zeros((n + 1, n + 1), np.int64)
    M[:n, :n] = np.round(np.minimum(np.nan_to_num(C, posinf=1e6), 1e6) * 100).astype(np.int64)  # cm
    M[n, :] = big  # the dummy end: reached from everywhere for free, left never
    M[:, 0] = big
    M[n, 0] = 0
    M[:n, n] = 0
    M[n, n] = 0
    manager = pywrapcp.RoutingIndexManager(n + 1, 1, [0], [n])
    routing = pywrapcp.RoutingModel(manager)
    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(M.tolist()))
    prm = pywrapcp.DefaultRoutingSearchParameters()
    prm.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    if time_limit is not None:
        prm.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
        prm.time_limit.FromMilliseconds(int(time_limit * 1000))
    sol = routing.SolveWithParameters(prm)
    if sol is None:  # cannot happen with a complete finite matrix; greedy as a fallback
        return sorted(range(1, n), key=lambda j: C[0, j])
    order, idx = [], routing.Start(0)
    while not routing.IsEnd(idx):
        node = manager.IndexToNode(idx)
        if node not in (0, n):
            order.append(node)
        idx = sol.Value(routing.NextVar(idx))
    return order


@njit(cache=True)
def _latency(C, w, seq):
    """Σ w[seq[k]] · (path cost from 0 to seq[k] along 0 → seq[0] → …)."""
    total, run, prev = 0.0, 0.0, 0
    for k in range(seq.shape[0]):
        run += C[prev, seq[k]]
        total += w[seq[k]] * run
        prev = seq[k]
    return total


@njit(cache=True)
def _latency_search(C, w, seq, max_passes):
    """Or-opt local search (move one node to any other place in the path), first improvement, for the
    information-weighted arrival cost (_latency). Deterministic; at most max_passes passes."""
    n = seq.shape[0]
    best = _latency(C, w, seq)
    trial = np.empty_like(seq)
    for _ in range(max_passes):
        improved = False
        for i in range(n):
            for j in range(n):
                if i == j:
                    continue
                # seq without element i, then element i inserted at position j
                node = seq[i]
                m = 0
                for k in range(n):
                    if k == i:
                        continue
                    if m == j:
                        trial[m] = node
                        m += 1
                    trial[m] = seq[k]
                    m += 1
                if m == j:
                    trial[m] = node
                v = _latency(C, w, trial)
                if v < best - 1e-9:
                    best = v
                    seq[:] = trial
                    improved = True
        if not improved:
            break
    return seq


def latency_order(C: np.ndarray, weight: np.ndarray, order: list[int], max_passes: int = 20) -> list[int]:
    """The open path `order` (nodes 1..n-1 of C, from node 0) improved for Σ weight · distance flown by the
    time the node is reached: the information-weighted arrival cost, what the coverage curve against
    distance (and so d95) measures. Or-opt moves from the TSP's path; deterministic."""
    if len(order) < 2:
        return list(order)
    seq = _latency_search(np.ascontiguousarray(C, np.float64), np.ascontiguousarray(weight, np.float64),
                          np.array(order, np.int64), max_passes)
    return [int(v) for v in seq]


class TourNavigator(TargetNavigator):
    """Same interface as TargetNavigator; goal modes "tour" (a path), "straight", "shortcut"."""

    name = "tour"

    def __init__(self, params: TourParams | None = None) -> None:
        super().__init__(params if params is not None else TourParams())
        open_tsp(np.ones((9, 9)))  # OR-Tools' first solve loads its solver: before the first map, not in it
        latency_order(np.ones((3, 3)), np.ones(3), [1, 2])  # and numba's kernel (compiled or loaded)
        self._yaw = 0.0
        self._pose: XY = (0.0, 0.0)
        self._goal_start: XY = (0.0, 0.0)
        self._wp_index = 0
        self._replans = 0
        self._graph = None
        self._tries: dict[tuple[int, int], tuple[int, float]] = {}  # cell → (failed tries, last try stamp)
        self._tour: list[XY] = []
        self._maps = 0  # maps taken in: a plan on the same map is the same plan
        # the viewpoint reached last: (cell, maps then, whether a plan since sent the vehicle back to it)
        self._at_viewpoint: tuple[tuple[int, int], int, bool] | None = None
        self.last_plan: dict = {}  # what the last plan saw (clusters, viewpoints, tour), for tests and views
        self.history: list[tuple] = []  # (stamp, pose xy, first viewpoint, its information, tour length)

    # --------------------------------------------------------------------------------------------- state

    def update(self, grid_spec, occupancy, pose, flight_status=None, stamp=None, goal_id=None) -> Decision:
        self._yaw = float(pose[2])
        self._pose = (float(pose[0]), float(pose[1]))
        return super().update(grid_spec, occupancy, pose, flight_status, stamp, goal_id)

    def _set_map(self, grid_spec, occupancy) -> None:
        super()._set_map(grid_spec, occupancy)
        self._graph = None
        self._maps += 1

    def _relaxed(self) -> Level:
        """The ladder's last level (every cell that keeps the safety radius, costed by missing clearance)."""
        return self._levels()[-1]

    def graph(self):
        """The relaxed level as a graph (csgraph), weighted by its clearance costs; cached per map."""
        if self._graph is None:
            lv = self._relaxed()
            self._graph = grid_graph(lv.passable, self.nav.spec.resolution, lv.cost)
        return self._graph

    # ------------------------------------------------------------------------------------------- planning

    def _refresh_points(self) -> None:  # the tour has no standing list of points: _plan builds it
        return

    def _blocked_by_failures(self) -> np.ndarray:
        """Cells within min_discover_distance / 2 of a dropped viewpoint."""
        spec = self.nav.spec
        out = np.zeros(spec.shape, bool)
        if not self.s.dropped:
            return out
        iy, ix = np.mgrid[0 : spec.height, 0 : spec.width]
        cx, cy = spec.cell_to_world(ix, iy)
        r = 0.5 * self.params.min_discover_distance
        for (x, y), _ in self.s.dropped:
            out |= (cx - x) ** 2 + (cy - y) ** 2 < r * r
        return out

    def plan_tour(self, xy: XY) -> dict:
        """Steps 1-5 of the module docstring on the current map, from the vehicle at xy. Returns
        {"clusters": n, "viewpoints": [(x, y, info)], "tour": [(x, y)], "path": cells to the first, ...};
        "tour" is empty when nothing is worth a visit, "unreachable" lists clusters with no reachable view."""
        nav, p = self.nav, self.params
        res = nav.spec.resolution
        relaxed = self._relaxed()
        start = nearest_passable(relaxed.passable, nav.cell_of(*xy), p.start_search_radius)
        out = {"clusters": 0, "viewpoints": [], "tour": [], "start": start}
        if start is None:
            return out
        # 1. frontier clusters
        near_free = ndimage.binary_dilation(nav.free, structure=np.ones((3, 3), bool))
        frontier = to_see(nav, p.seen_well_fraction) & near_free & ~nav.occupied
        lab, n = ndimage.label(frontier, structure=np.ones((3, 3), bool))
        labels = np.full(nav.spec.shape, -1, np.int64)
        n_clusters = 0
        flat_lab = lab.ravel()
        cells_of = np.argsort(flat_lab, kind="stable")  # the cells of each label, label by label
        bounds = np.searchsorted(flat_lab[cells_of], np.arange(1, n + 2))
        w = nav.spec.width
        for k in range(n):
            idx = cells_of[bounds[k] : bounds[k + 1]]
            iy, ix = idx // w, idx % w
            cx, cy = nav.spec.cell_to_world(ix, iy)
            for part in split_cluster(np.column_stack([cx, cy]), p.cluster_size):
                labels[iy[part], ix[part]] = n_clusters
                n_clusters += 1
        out["clusters"] = n_clusters
        if n_clusters == 0:
            return out
        # 2. candidate viewpoints: open-space cells near the frontier, reachable now (every viewpoint_stride-th
        # cell each way: the view of a cell and of its neighbour differ little, and this bounds the cost)
        d_start = csgraph_dijkstra(self.graph(), indices=start[1] * w + start[0])
        reach = np.isfinite(d_start).reshape(nav.spec.shape)
        low = min(p.min_clearance_for_open_space, p.clearance_for_open_space)
        stand = nav.all_free_within(p.clearance_for_open_space) | (
            nav.all_free_within(low) & (nav.clearance_m() >= p.safety_radius - 1e-9))
        near_frontier = ndimage.distance_transform_edt(~frontier) <= p.view_radius / res
        lattice = np.zeros(nav.spec.shape, bool)
        lattice[:: p.viewpoint_stride, :: p.viewpoint_stride] = True
        usable = stand & ~self._blocked_by_failures()  # not near a dropped viewpoint
        cand = usable & reach & near_frontier & lattice
        cand[start[1], start[0]] |= usable[start[1], start[0]]  # where the vehicle is counts too
        cy_, cx_ = np.nonzero(cand)
        if cy_.size == 0:
            return out
        info, counts = visibility.cluster_views(nav, labels, n_clusters, p.worth_radius, p.view_radius,
                                                p.seen_well_fraction, cy_, cx_, visibility.cell_classes(nav))
        # a cluster's candidates (seeing >= half as many of its cells as its best) and viewpoint (the most
        # informative of them); 3. the termination rule
        threshold = worth_threshold(nav, p)
        best = counts.max(axis=0)
        ok = (counts >= 0.5 * best[None, :]) & (best[None, :] > 0)
        ranked = np.argsort(-np.where(ok, info[:, None], -np.inf), axis=0, kind="stable")  # per cluster
        views = []  # (info, cluster, [candidate indices, most informative first])
        for c in np.flatnonzero(best > 0):
            top = ranked[:, c][: p.refine_candidates]
            top = top[ok[top, c]]
            if info[top[0]] >= threshold:
                views.append((float(info[top[0]]), int(c), top))
        out["viewpoints"] = [(*nav.centre_of(int(cx_[v[2][0]]), int(cy_[v[2][0]])), v[0]) for v in views]
        if not views:
            return out
        # one viewpoint per cell: clusters sharing a best viewpoint are visited together
        uniq: dict[int, tuple] = {}
        for v in views:
            key = int(v[2][0])
            if key not in uniq or v[0] > uniq[key][0]:
                uniq[key] = v
        views = sorted(uniq.values(), key=lambda v: -v[0])[: p.max_viewpoints]
        # 4. the global tour on path costs (weighted as the relaxed level) from the vehicle
        nodes = [start] + [(int(cx_[v[2][0]]), int(cy_[v[2][0]])) for v in views]
        flat = [c[1] * nav.spec.width + c[0] for c in nodes]
        D = csgraph_dijkstra(self.graph(), indices=flat)[:, flat]
        C = np.where(np.isfinite(D), D, 1e6)
        for j in range(1, len(nodes)):
            bx, by = nav.centre_of(*nodes[j])
            turn = abs(math.remainder(math.atan2(by - xy[1], bx - xy[0]) - self._yaw, 2.0 * math.pi))
            C[0, j] += p.yaw_cost * turn
        order = open_tsp(C)
        if p.order == "information":
            weight = np.zeros(len(nodes))
            weight[1:] = [v[0] for v in views]
            order = latency_order(C, weight, order)
        # 5. local refinement of the first clusters' viewpoints
        chosen = [nodes[j] for j in order]
        depth = min(p.refine_depth, len(order))
        if depth and p.refine_candidates > 1:
            options = [[(int(cx_[k]), int(cy_[k])) for k in views[j - 1][2]] for j in order[:depth]]
            after = chosen[depth] if depth < len(chosen) else None
            chosen[:depth] = self._refine(start, options, after)
        out["tour"] = [nav.centre_of(*c) for c in chosen]
        out["tour_cells"] = chosen
        out["info"] = [views[j - 1][0] for j in order]
        return out

    def _refine(self, start, options: list[list[tuple[int, int]]], after) -> list[tuple[int, int]]:
        """The viewpoints of the first clusters (one of each cluster's options, in tour order) minimising
        the path start → v1 → … → vk (→ after)."""
        w = self.nav.spec.width
        cells = [start] + [c for opts in options for c in opts] + ([after] if after is not None else [])
        flat = [c[1] * w + c[0] for c in cells]
        D = csgraph_dijkstra(self.graph(), indices=flat)[:, flat]
        index = {c: i for i, c in enumerate(cells)}
        # dynamic programme over the layers
        best = {start: (0.0, [])}
        for opts in options:
            nxt = {}
            for c in opts:
                for prev, (cost, path) in best.items():
                    v = cost + D[index[prev], index[c]]
                    if c not in nxt or v < nxt[c][0]:
                        nxt[c] = (v, path + [c])
            best = nxt
        if after is not None:
            best = {c: (cost + D[index[c], index[after]], path) for c, (cost, path) in best.items()}
        return min(best.values(), key=lambda t: t[0])[1]

    def _plan(self, xy: XY, stamp: float | None) -> Decision:
        self._pose = xy
        here = self._at_viewpoint
        if here is not None and here[2] and here[1] == self._maps:
            return Decision("wait", None, self.status(), "at the viewpoint: waiting for a map of what it sees")
        plan = self.plan_tour(xy)
        self.last_plan = plan
        self._tour = plan["tour"]
        # the status's points: the tour's viewpoints
        self.s.to_visit = [Point(v) for v in self._tour]
        if not self._tour:
            self.s.done_reason = (f"no frontier worth a visit: {len(self.s.visited)} viewpoints visited, "
                                  f"{self.s.pruned} seen from the way, {len(self.s.dropped)} dropped")
            return Decision("done", None, self.status(), self.s.done_reason)
        if here is not None and tuple(plan["tour_cells"][0]) == here[0]:
            # The tour sends the vehicle to where it is. On the map of its arrival that is the map's lag; on a
            # newer one, what it was to see cannot be seen from there (below the scan plane, in the blind
            # sector, beyond a gap finer than a cell): a failed try per map, dropped after max_tries. Before,
            # the vehicle was sent 0 m to the same viewpoint at every tick until the mission's time limit.
            if here[1] != self._maps:
                self._failed(self._tour[0], "reached, and what it was to see still unseen", stamp,
                             count_always=True)
            self._at_viewpoint = (here[0], self._maps, True)
            return Decision("wait", None, self.status(), "at the viewpoint: waiting for a map of what it sees")
        self._at_viewpoint = None
        goal = self._goal_to(xy, plan["tour_cells"][0], plan["start"])
        self.history.append((stamp, xy, self._tour[0], plan["info"][0], len(self._tour)))
        if goal is None:
            self._failed(self._tour[0], "no path", stamp, count_always=True)
            return Decision("wait", None, self.status(), "no path to the tour's first viewpoint now")
        return self._issue(goal, stamp)

    def _goal_to(self, xy: XY, cell: tuple[int, int], start: tuple[int, int]) -> Goal | None:
        nav = self.nav
        dest = nav.centre_of(*cell)
        if self.flyable(xy, dest):
            return self._new_goal(dest, [dest], "straight", xy)
        w = nav.spec.width
        _, pred = csgraph_dijkstra(self.graph(), indices=start[1] * w + start[0], return_predecessors=True)
        cur, path = cell[1] * w + cell[0], []
        src = start[1] * w + start[0]
        while cur != src:
            if cur < 0:
                return None
            path.append((cur % w, cur // w))
            cur = int(pred[cur])
        path.append(start)
        path.reverse()
        waypoints = [nav.centre_of(*c) for c in path]
        if start != nav.cell_of(*xy):
            waypoints = [nav.centre_of(*start), *waypoints]
        waypoints = self.smooth(xy, waypoints)
        return self._new_goal(dest, waypoints, "tour", xy)

    def smooth(self, xy: XY, waypoints: list[XY]) -> list[XY]:
        """Line-of-sight shortening on the relaxed level (isFlyable at its step): from the pose, jump to the
        farthest waypoint still flyable."""
        lv = self._relaxed()
        out: list[XY] = []
        anchor, i, n = xy, 0, len(waypoints)
        while i < n:
            j = n - 1
            while j > i and not is_flyable(self.nav, anchor, waypoints[j], lv.passable, lv.step):
                j -= 1
            out.append(waypoints[j])
            anchor, i = waypoints[j], j + 1
        return out

    # ------------------------------------------------------------------------------------------ in flight

    def _issue(self, goal: Goal, stamp: float | None) -> Decision:
        self._wp_index = 0
        self._goal_start = self._pose
        return super()._issue(goal, stamp)

    def _in_flight(self, xy: XY, stamp: float | None) -> Decision | None:
        g, p = self.goal, self.params
        self._pose = xy
        wps = g.waypoints
        while self._wp_index < len(wps) - 1 and math.dist(wps[self._wp_index], xy) < 0.75:
            self._wp_index += 1
        ix, iy = self.nav.cell_of(*g.destination)
        inside = self.nav.spec.contains(ix, iy)
        reason = None
        if not inside or not self.nav.free[iy, ix]:
            reason = "viewpoint not free"
        else:
            info = visibility.expected_information(self.nav, p.worth_radius, p.seen_well_fraction,
                                                   self._cell_mask(ix, iy))[iy, ix]
            if info < worth_threshold(self.nav, p):
                reason = "viewpoint seen"
            elif not self._rest_flyable(wps[self._wp_index - 1] if self._wp_index else self._goal_start,
                                        wps[self._wp_index:]):
                reason = "path blocked"
        if reason is None:
            if p.shortcut and len(wps) - self._wp_index > 1 and self.flyable(xy, g.destination):
                return self._issue(self._new_goal(g.destination, [g.destination], "shortcut", xy), stamp)
            return None
        self._replans += 1
        if reason == "viewpoint seen":  # seen from the way there: not a failure, and not a visit
            self.s.pruned += 1
            self.goal = None
            self._replans = 0
        elif self._replans > MAX_REPLANS:
            self._replans = 0
            self._failed(g.destination, "path kept being blocked", stamp, count_always=True)
            self.goal = None
        else:
            self.goal = None
        d = self._plan(xy, stamp)
        return d if d.action != "wait" else Decision("wait", None, self.status(), f"replan ({reason}): {d.reason}")

    def _cell_mask(self, ix: int, iy: int) -> np.ndarray:
        m = np.zeros(self.nav.spec.shape, bool)
        m[iy, ix] = True
        return m

    def _rest_flyable(self, start: XY, rest: list[XY]) -> bool:
        lv = self._relaxed()
        prev = start
        for w in rest:
            if not is_flyable(self.nav, prev, w, lv.passable, lv.step):
                return False
            prev = w
        return True

    def _reached(self, goal: Goal) -> None:
        self._replans = 0
        self._at_viewpoint = (self.nav.cell_of(*goal.destination), self._maps, False)
        super()._reached(goal)

    def _failed(self, xy: XY, reason: str, stamp: float | None, count_always: bool = False) -> None:
        """A failed try on the viewpoint's cell; the cell is dropped after max_tries (no viewpoint near it
        again). No-path tries count at most every retry_interval."""
        if self.goal is not None and self.goal.destination == xy:
            self.goal = None
        cell = self.nav.cell_of(*xy) if self.nav is not None else (0, 0)
        tries, last = self._tries.get(cell, (0, -math.inf))
        if not count_always and stamp is not None and stamp - last < self.params.retry_interval:
            return
        tries += 1
        self._tries[cell] = (tries, stamp if stamp is not None else last)
        if tries >= self.params.max_tries:
            self.s.dropped.append((xy, f"{reason} ({tries} tries)"))
