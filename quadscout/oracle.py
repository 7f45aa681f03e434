"""`quadscout oracle`: a short tour that sees the building, planned on the true map: the reference d_oracle.

    quadscout oracle --map M [--start N] [--out tour.json] [--png tour.png] [--no-cache] [--set k=v ...]

Given the world file (this command and the sensors and metrics services are the only ones that read the true
map), it plans a tour from the start pose that sees >= 95 % of the reachable free space (the metrics service's
coverage, on its 0.1 m truth grid) with the same sensor and the same clearance rules as the planners:

1. Candidate viewpoints: every navigation-grid cell (the planner's 0.5 m cells, built by its own
   build_navgrid from a perfect map) where FindOpenSpaces could put a point — free with the full
   clearance_for_open_space square, or with the relaxed one and at least safety_radius from every obstacle —
   and that the vehicle can reach from the start under the planner's clearance ladder (clearance_levels).
2. What each one sees: the LIDAR's scan plane (the flight altitude plus the LIDAR mount), 30 m range,
   rays every 0.125° all round (the vehicle turns at a stop; the Hokuyo's 270° and 0.25° swept by the turn),
   ray-cast cell by cell on the truth grid, each ray ending at the first solid. The start sees what it sees.
3. The viewpoints: a greedy set cover (the viewpoint that adds most unseen cells, until 95 %), then a local
   search that replaces or removes viewpoints while the coverage stays >= 95 % and the tour gets shorter
   (the cost of a set is its tour, not its size).
4. The order: an open travelling-salesman path from the start over the viewpoints (OR-Tools' routing
   solver; the path need not return), on the lengths of the planner's own A* paths between them (the
   first level of the clearance ladder that has a path).
5. The legs: the planner's A* path between consecutive viewpoints, shortened by line of sight (isFlyable
   on the same level), as the frontier and tour planners fly them. d_oracle is their total length.

The result is cached per (world file contents, start, the parameters that shape it) under the user's cache
directory ($XDG_CACHE_HOME or ~/.cache, quadscout/oracle/): computed on first use, read afterwards.
`annotate(run_folder)` adds it to a run's report.json (oracle, d95_over_oracle) and writes oracle.json beside it.

Limits: a viewpoint is a stop; what the vehicle sees on the way between stops is not counted, so d_oracle
is the length of a tour that would see 95 % even with the LIDAR off in between — what a planner that
chooses stops (target, frontier, tour) can be compared with. It is a heuristic, not a proven optimum; on
small worlds the test compares it with the exact optimum by brute force.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from scipy.sparse.csgraph import dijkstra

from quadscout.common.config import ConfigError, add_config_args, load_config
from quadscout.common.mapio import write_json_atomic
from quadscout.common.world import World, load_world, resolve_world_path
from quadscout.services.navigation.tour import open_tsp
from quadscout.services.navigation.visibility import ray_walk_start, ray_walk_step

VERSION = 1  # of the algorithm: part of the cache key
COVERAGE = 0.95
SQRT2 = math.sqrt(2.0)


@dataclass
class OracleParams:
    """What shapes the tour (all part of the cache key)."""

    coverage: float = COVERAGE  # fraction of the reachable free cells to see
    range_max: float = 30.0  # m, the LIDAR's
    ray_step_deg: float = 0.125  # angle between rays, all round
    lidar_height: float = 0.503  # m: vehicle.operating_altitude + vehicle.lidar_mount z
    stride: int = 1  # every stride-th navigation cell (in x and y) is a candidate viewpoint
    local_search: bool = True
    tsp_time_limit: float = 2.0  # s per OR-Tools solve (guided local search)
    max_swap_distance: float = 8.0  # m: a viewpoint is replaced only by candidates this close to it


@dataclass
class Oracle:
    """The tour. Lengths in m, positions world (x, y) m."""

    map: str
    start: int
    start_xy: tuple[float, float]
    d_oracle: float  # the tour's length, legs shortened by line of sight
    d_astar: float  # the same tour along the A* grid paths (turning points)
    coverage: float  # of the reachable free cells, seen from the start and the viewpoints
    reachable_cells: int
    viewpoints: list[tuple[float, float]]  # in visiting order (without the start)
    legs: list[list[tuple[float, float]]]  # waypoints of each leg (start of the leg excluded)
    candidates: int
    params: dict
    compute_s: float = 0.0
    version: int = VERSION
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------------- visibility


@njit(cache=True)
def _view(occ, index, ox, oy, nrays, max_t, stamp, k, buf):
    """Cells (their `index`, >= 0 for the cells that count) seen from (ox, oy) (cell units): rays all round,
    cell by cell (the navigator's ray walk), each ending at the first occupied cell or at max_t cells. Writes
    them into buf; returns how many."""
    h, w = occ.shape
    n = 0
    ix0, iy0 = int(math.floor(ox)), int(math.floor(oy))
    if 0 <= ix0 < w and 0 <= iy0 < h and index[iy0, ix0] >= 0 and stamp[iy0, ix0] != k:
        stamp[iy0, ix0] = k
        buf[n] = index[iy0, ix0]
        n += 1
    for r in range(nrays):
        a = 2.0 * math.pi * (r + 0.5) / nrays
        ix, iy, sx, sy, tx, ty, ddx, ddy = ray_walk_start(ox, oy, math.cos(a), math.sin(a))
        while True:
            t, ix, iy, tx, ty = ray_walk_step(ix, iy, sx, sy, tx, ty, ddx, ddy)
            if t > max_t or ix < 0 or iy < 0 or ix >= w or iy >= h or occ[iy, ix]:
                break
            j = index[iy, ix]
            if j >= 0 and stamp[iy, ix] != k:
                stamp[iy, ix] = k
                buf[n] = j
                n += 1
    return n


def visibility_sets(world: World, truth_spec, reachable: np.ndarray, points: np.ndarray,
                    params: OracleParams) -> list[np.ndarray]:
    """For each viewpoint (world x, y), the indices (into the reachable cells, row-major) it sees."""
    spec, occ = world.occupancy(truth_spec.resolution, z=params.lidar_height)
    if spec != truth_spec:
        raise ValueError(f"truth grids differ: {spec} vs {truth_spec}")
    index = np.full(reachable.shape, -1, np.int64)
    iy, ix = np.nonzero(reachable)
    index[iy, ix] = np.arange(iy.size)
    stamp = np.full(reachable.shape, -1, np.int64)
    buf = np.empty(iy.size, np.int64)
    nrays = int(round(360.0 / params.ray_step_deg))
    max_t = params.range_max / spec.resolution
    out = []
    for k, (x, y) in enumerate(np.asarray(points, float).reshape(-1, 2)):
        ox, oy = (x - spec.origin_x) / spec.resolution, (y - spec.origin_y) / spec.resolution
        n = _view(occ, index, ox, oy, nrays, max_t, stamp, k, buf)
        out.append(np.sort(buf[:n].copy()))
    return out


# ------------------------------------------------------------------------------------------- distances


class Roads:
    """Shortest paths between navigation cells on the planner's clearance ladder: the first level (of
    target.clearance_levels) on which both ends are connected; lengths geometric (m)."""

    def __init__(self, nav, tparams) -> None:
        from quadscout.services.navigation.target import clearance_levels

        self.nav = nav
        self.levels = clearance_levels(nav, tparams)
        self.res = nav.spec.resolution
        self.graphs = [self._graph(lv.passable) for lv in self.levels]
        self.cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def _graph(self, passable: np.ndarray):
        from quadscout.services.navigation.astar import grid_graph

        return grid_graph(passable, self.res)

    def flat(self, cell: tuple[int, int]) -> int:
        return cell[1] * self.nav.spec.width + cell[0]

    def from_sources(self, cells: list[tuple[int, int]], level: int) -> tuple[np.ndarray, np.ndarray]:
        src = [self.flat(c) for c in cells]
        d, pred = dijkstra(self.graphs[level], indices=src, return_predecessors=True)
        return d, pred

    def matrix(self, cells: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray, list]:
        """(lengths m (n, n), level used (n, n), predecessors per level) between the cells."""
        n = len(cells)
        flat = [self.flat(c) for c in cells]
        D = np.full((n, n), np.inf)
        L = np.full((n, n), -1, int)
        preds = []
        for lv in range(len(self.levels)):
            d, pred = self.from_sources(cells, lv)
            preds.append(pred)
            sub = d[:, flat]
            todo = ~np.isfinite(D) & np.isfinite(sub)
            D[todo] = sub[todo]
            L[todo] = lv
        return D, L, preds

    def path(self, pred: np.ndarray, i: int, a: tuple[int, int], b: tuple[int, int]) -> list[tuple[int, int]]:
        w = self.nav.spec.width
        out = [b]
        cur = self.flat(b)
        src = self.flat(a)
        while cur != src:
            cur = int(pred[i, cur])
            if cur < 0:
                raise ValueError("no path")
            out.append((cur % w, cur // w))
        return out[::-1]


# ------------------------------------------------------------------------------------------------- tour


def path_cost(D: np.ndarray, order: list[int]) -> float:
    seq = [0, *order]
    return float(sum(D[seq[i], seq[i + 1]] for i in range(len(seq) - 1)))


def cheapest_insertion(D: np.ndarray, order: list[int], node: int) -> tuple[float, int]:
    """(added cost, position) of inserting `node` into the open path 0 → order."""
    seq = [0, *order]
    best = (D[seq[-1], node], len(order))  # at the end
    for i in range(len(seq) - 1):
        a, b = seq[i], seq[i + 1]
        c = D[a, node] + D[node, b] - D[a, b]
        if c < best[0]:
            best = (c, i)
    return best


def greedy_cover(sets: list[np.ndarray], n_cells: int, need: int, covered0: np.ndarray) -> list[int]:
    """Indices of sets, greedily (most new cells first, lazily re-evaluated), until `need` cells are covered."""
    import heapq

    covered = covered0.copy()
    count = int(covered.sum())
    heap = [(-s.size, i) for i, s in enumerate(sets)]
    heapq.heapify(heap)
    chosen = []
    while count < need and heap:
        neg, i = heapq.heappop(heap)
        gain = int((~covered[sets[i]]).sum())
        if gain == 0:
            continue
        if heap and gain < -heap[0][0]:
            heapq.heappush(heap, (-gain, i))
            continue
        chosen.append(i)
        covered[sets[i]] = True
        count += gain
    return chosen


@dataclass
class Problem:
    """The covering-tour problem of one (world, start): candidate viewpoints, what each sees, the distances."""

    world: World
    start: int
    start_xy: tuple[float, float]
    start_cell: tuple[int, int]
    nav: Any  # the planner's NavGrid of the perfect map
    roads: Roads
    cells: list[tuple[int, int]]  # candidate viewpoints (navigation cells)
    pts: np.ndarray  # their centres (n, 2), world m
    sets: list[np.ndarray]  # the reachable cells each sees (indices)
    covered0: np.ndarray  # bool per reachable cell: seen from the start
    n_cells: int  # reachable cells
    need: int  # cells to see (ceil(coverage * n_cells))
    D_all: np.ndarray  # (n + 1, n + 1) A* path lengths (m); node 0 the start, node i + 1 candidate i
    params: OracleParams

    def tour_cost(self, tour: list[int]) -> float:
        """The A* length (m) of start -> tour[0] -> ... (candidate indices)."""
        seq = [0, *[i + 1 for i in tour]]
        return float(sum(self.D_all[seq[k], seq[k + 1]] for k in range(len(seq) - 1)))

    def coverage(self, tour: list[int]) -> int:
        """Reachable cells seen from the start and the viewpoints of `tour`."""
        union = self.covered0.copy()
        for i in tour:
            union[self.sets[i]] = True
        return int(union.sum())


def prepare(world_name: str, start: int = 0, overrides: list[str] | tuple[str, ...] = (),
            params: OracleParams | None = None, config: str | None = None, log=None) -> Problem:
    """Steps 1 and 2 of the module docstring, and the A* distances between every two candidates."""
    from quadscout.services.metrics.accumulator import TruthGrids
    from quadscout.services.metrics.params import MetricsParams
    from quadscout.services.navigation.navgrid import build_navgrid
    from quadscout.services.navigation.target import nearest_passable

    say = log or (lambda *a: None)
    cfg = load_config(config, list(overrides), check_services=False)
    tp = cfg.service("navigation").target
    mp: MetricsParams = cfg.service("metrics")
    op = params or OracleParams(lidar_height=float(cfg.vehicle.operating_altitude + cfg.vehicle.lidar_mount[2]))
    world = load_world(world_name)
    if not 0 <= start < len(world.starts):
        raise ValueError(f"{world.path}: start {start}: the world has {len(world.starts)} start poses")
    sp = world.starts[start]
    sxy = (float(sp.x), float(sp.y))
    truth = TruthGrids.from_world(world, sxy, mp)
    reach = truth.reachable
    n_cells = int(reach.sum())
    # the planner's navigation grid of a perfect map (0.05 m mapper cells at the LIDAR's height)
    fspec, focc = world.occupancy(0.05, z=op.lidar_height)
    nav = build_navgrid(fspec, np.where(focc, 100, 0).astype(np.int8), tp.map_resolution, tp.occupied_threshold,
                        tp.free_threshold, tp.min_occupied_cells, tp.min_free_fraction)
    roads = Roads(nav, tp)
    start_cell = nearest_passable(roads.levels[-1].passable, nav.cell_of(*sxy), tp.start_search_radius)
    if start_cell is None:
        raise ValueError(f"{world.path}: start {start} at {sxy} has no passable cell near it")
    low = min(tp.min_clearance_for_open_space, tp.clearance_for_open_space)
    open_space = nav.all_free_within(tp.clearance_for_open_space) | (
        nav.all_free_within(low) & (nav.clearance_m() >= tp.safety_radius - 1e-9))
    d_start, _ = roads.from_sources([start_cell], len(roads.levels) - 1)
    cand = open_space & np.isfinite(d_start[0]).reshape(nav.spec.shape)
    if op.stride > 1:
        keep = np.zeros_like(cand)
        keep[:: op.stride, :: op.stride] = True
        cand &= keep
    cy, cx = np.nonzero(cand)
    cells = [(int(x), int(y)) for x, y in zip(cx, cy, strict=True)]
    pts = np.array([nav.centre_of(*c) for c in cells]).reshape(-1, 2)
    say(f"{len(cells)} candidate viewpoints, {n_cells} reachable cells: what each sees ...")
    sets = visibility_sets(world, truth.spec, reach, np.vstack([np.array([sxy]), pts]), op)
    covered0 = np.zeros(n_cells, bool)
    covered0[sets[0]] = True
    say("distances between the candidates ...")
    D_all = roads.matrix([start_cell] + cells)[0]
    return Problem(world, start, sxy, start_cell, nav, roads, cells, pts, sets[1:], covered0, n_cells,
                   int(math.ceil(op.coverage * n_cells)), D_all, op)


def plan(pb: Problem, log=None) -> list[int]:
    """Steps 3 and 4: the viewpoints (candidate indices) in visiting order."""
    say = log or (lambda *a: None)
    chosen = [] if pb.covered0.sum() >= pb.need else greedy_cover(pb.sets, pb.n_cells, pb.need, pb.covered0)
    say(f"greedy set cover: {len(chosen)} viewpoints")
    sel = [0] + [i + 1 for i in chosen]
    order = open_tsp(pb.D_all[np.ix_(sel, sel)], time_limit=pb.params.tsp_time_limit)
    tour = [chosen[k - 1] for k in order]
    if pb.params.local_search and tour:
        tour = _improve(tour, pb.sets, pb.covered0, pb.need, pb.pts, pb.D_all, pb.params, say)
    return tour


def legs_of(pb: Problem, tour: list[int]) -> tuple[list[list[tuple[float, float]]], float, float]:
    """Step 5: each leg's waypoints (the planner's A* path shortened by line of sight on its level), the
    tour's length along the A* paths and along the shortened legs (m)."""
    from quadscout.services.navigation.target import is_flyable

    nav, roads = pb.nav, pb.roads
    node_cells = [pb.start_cell] + [pb.cells[i] for i in tour]
    D, L, preds = roads.matrix(node_cells)
    legs, d_astar, d_smooth = [], 0.0, 0.0
    for k in range(len(node_cells) - 1):
        lv = int(L[k, k + 1])
        xy = [nav.centre_of(*c) for c in roads.path(preds[lv], k, node_cells[k], node_cells[k + 1])]
        if k == 0:
            xy[0] = pb.start_xy  # from where the vehicle is, not its cell's centre
        d_astar += sum(math.dist(xy[m], xy[m + 1]) for m in range(len(xy) - 1))
        level = roads.levels[lv]
        out, anchor, i = [], xy[0], 0
        while i < len(xy) - 1:
            j = len(xy) - 1
            while j > i + 1 and not is_flyable(nav, anchor, xy[j], level.passable, level.step):
                j -= 1
            d_smooth += math.dist(anchor, xy[j])
            out.append(xy[j])
            anchor, i = xy[j], j
        legs.append([(float(x), float(y)) for x, y in out])
    return legs, d_astar, d_smooth


def compute(world_name: str, start: int = 0, overrides: list[str] | tuple[str, ...] = (),
            params: OracleParams | None = None, config: str | None = None, log=None) -> Oracle:
    """Plan the oracle's tour (module docstring)."""
    t0 = time.monotonic()
    pb = prepare(world_name, start, overrides, params, config, log)
    tour = plan(pb, log)
    legs, d_astar, d_smooth = legs_of(pb, tour)
    seen = pb.coverage(tour)
    notes = []
    if seen < pb.need:
        notes.append(f"the candidates see only {seen / pb.n_cells:.3f} of the reachable cells")
    return Oracle(pb.world.name, start, pb.start_xy, d_smooth, d_astar, seen / pb.n_cells, pb.n_cells,
                  [tuple(map(float, pb.pts[i])) for i in tour], legs, len(pb.cells), asdict(pb.params),
                  time.monotonic() - t0, VERSION, notes)


def _improve(tour: list[int], sets: list[np.ndarray], covered0: np.ndarray, need: int, pts: np.ndarray,
             D_all: np.ndarray, op: OracleParams, say) -> list[int]:
    """Local search on the viewpoints: drop one, or replace it by a candidate within max_swap_distance
    inserted where it costs least, whenever the coverage stays >= need and the path gets shorter; after each
    round the order is solved again. First improvement, until a round changes nothing (at most 30)."""
    base = np.zeros(covered0.size, np.int32)
    base[covered0] = 1_000_000  # the start's cells are always seen

    def D(i: int, j: int) -> float:  # candidate indices, -1 = the start
        return float(D_all[i + 1, j + 1])

    def cost(seq: list[int]) -> float:
        full = [-1, *seq]
        return sum(D(full[k], full[k + 1]) for k in range(len(full) - 1))

    def insertion(seq: list[int], u: int) -> tuple[float, int]:
        full = [-1, *seq]
        best = (D(full[-1], u), len(seq))
        for k in range(len(full) - 1):
            c = D(full[k], u) + D(u, full[k + 1]) - D(full[k], full[k + 1])
            if c < best[0]:
                best = (c, k)
        return best

    length = cost(tour)
    for rnd in range(1, 31):
        improved = False
        for v in list(tour):
            count = base.copy()
            for u in tour:
                count[sets[u]] += 1
            count[sets[v]] -= 1
            have = int((count > 0).sum())
            rest = [u for u in tour if u != v]
            rest_cost = cost(rest)
            best = (rest_cost, None, 0) if have >= need else (math.inf, None, 0)
            zero = count == 0
            near = np.flatnonzero(np.hypot(*(pts - pts[v]).T) <= op.max_swap_distance)
            for u in near:
                u = int(u)
                if u == v or u in rest or have + int(zero[sets[u]].sum()) < need:
                    continue
                add, pos = insertion(rest, u)
                if rest_cost + add < best[0]:
                    best = (rest_cost + add, u, pos)
            if best[0] < length - 1e-6:
                new = list(rest)
                if best[1] is not None:
                    new.insert(best[2], best[1])
                tour, length, improved = new, best[0], True
        if tour:
            sel = [0] + [i + 1 for i in tour]
            order = open_tsp(D_all[np.ix_(sel, sel)], time_limit=op.tsp_time_limit)
            re = [tour[k - 1] for k in order]
            if cost(re) < length - 1e-6:
                tour, length, improved = re, cost(re), True
        say(f"local search round {rnd}: {len(tour)} viewpoints, {length:.1f} m of A* paths")
        if not improved:
            break
    return tour


# ------------------------------------------------------------------------------------------------- cache


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "quadscout" / "oracle"


def cache_key(world_name: str, start: int, overrides: list[str] | tuple[str, ...], config: str | None) -> str:
    """A digest of everything the tour depends on: the world file (and those it extends, by their text), the
    start, the planner's and the metrics' parameters and the oracle's own version."""
    cfg = load_config(config, list(overrides), check_services=False)
    world = load_world(world_name)
    h = hashlib.sha256()
    path = resolve_world_path(world_name)
    seen = set()
    while path is not None and path not in seen:  # the file and its bases
        seen.add(path)
        text = Path(path).read_text()
        h.update(text.encode())
        base = None
        for line in text.splitlines():
            if line.strip().startswith("extends"):
                base = line.split("=", 1)[1].strip().strip('"').strip("'")
        path = resolve_world_path(base if "/" in (base or "") else base) if base else None
    nav = cfg.service("navigation").target
    h.update(json.dumps({"start": start, "target": asdict(nav), "metrics_res": cfg.service("metrics").coverage_resolution,
                         "truth_z": cfg.service("metrics").truth_z,
                         "altitude": cfg.vehicle.operating_altitude, "lidar": list(cfg.vehicle.lidar_mount),
                         "oracle": asdict(OracleParams()), "version": VERSION}, sort_keys=True).encode())
    return f"{world.name}-s{start}-{h.hexdigest()[:16]}"


def get(world_name: str, start: int = 0, overrides: list[str] | tuple[str, ...] = (), config: str | None = None,
        use_cache: bool = True, log=None) -> dict:
    """The oracle of (world, start) as a dict (Oracle.to_json()), from the cache or computed (and cached)."""
    key = cache_key(world_name, start, overrides, config)
    path = cache_dir() / f"{key}.json"
    if use_cache and path.exists():
        try:
            data = json.loads(path.read_text())
            if data.get("version") == VERSION:
                data["cached"] = True
                return data
        except (OSError, json.JSONDecodeError):
            pass
    data = compute(world_name, start, overrides, config=config, log=log).to_json()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, data)
    except OSError:
        pass
    data["cached"] = False
    return data


def annotate(folder: str | Path, overrides: list[str] | tuple[str, ...] = (), config: str | None = None,
             log=None) -> dict | None:
    """Add the oracle of a run's map and start to its report.json (oracle {d_oracle, viewpoints, ...},
    d95_over_oracle) and write oracle.json beside it. `config` and `overrides`: the run's own (a run at another
    altitude or clearance is compared with the tour planned with them). Returns the oracle, or None without a
    report."""
    folder = Path(folder)
    rp = folder / "report.json"
    if not rp.exists():
        return None
    rep = json.loads(rp.read_text())
    info = rep.get("run") or {}
    world = info.get("map_path") or info.get("map")
    start = info.get("start", 0)
    if world is None:
        return None
    orc = get(world, int(start), overrides, config, log=log)
    write_json_atomic(folder / "oracle.json", orc)
    d95 = rep.get("d95")
    rep["oracle"] = {"d_oracle": orc["d_oracle"], "viewpoints": len(orc["viewpoints"]), "coverage": orc["coverage"]}
    rep["d_oracle"] = orc["d_oracle"]
    rep["d95_over_oracle"] = (d95 / orc["d_oracle"]) if (d95 is not None and orc["d_oracle"] > 0) else None
    write_json_atomic(rp, rep)
    return orc


# ----------------------------------------------------------------------------------------------------- CLI


def render(orc: dict, out_png: str) -> None:
    """The world with the tour drawn over it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from quadscout.map_render import render_map  # noqa: F401 - the same look as `quadscout map render`

    world = load_world(orc["map"])
    spec, occ = world.occupancy(0.05, z=0.5)
    fig = Figure(figsize=(10, 10 * spec.height / max(spec.width, 1) + 1))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    ax.imshow(occ, origin="lower", cmap="gray_r", extent=(spec.origin_x, spec.origin_x + spec.width * spec.resolution,
                                                          spec.origin_y, spec.origin_y + spec.height * spec.resolution))
    pts = [tuple(orc["start_xy"])]
    for leg in orc["legs"]:
        pts += [tuple(p) for p in leg]
    xy = np.array(pts)
    ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=1.5)
    vp = np.array(orc["viewpoints"]).reshape(-1, 2)
    ax.plot(*orc["start_xy"], "s", color="tab:green", ms=8, label="start")
    for k, (x, y) in enumerate(vp, 1):
        ax.plot(x, y, "o", color="tab:red", ms=6)
        ax.annotate(str(k), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_title(f"{orc['map']} start {orc['start']}: oracle tour {orc['d_oracle']:.1f} m, "
                 f"{len(vp)} stops, coverage {100 * orc['coverage']:.1f} %")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    fig.savefig(out_png, dpi=110, bbox_inches="tight")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadscout oracle", description=__doc__.split("\n\n")[0])
    ap.add_argument("--map", required=True, help="world (maps/NAME.toml or a path)")
    ap.add_argument("--start", type=int, default=0, help="start pose index")
    ap.add_argument("--out", default=None, help="write the tour as JSON here")
    ap.add_argument("--png", default=None, help="draw the tour over the world here")
    ap.add_argument("--no-cache", action="store_true", help="compute afresh (and replace the cached tour)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    add_config_args(ap)
    args = ap.parse_args(argv)
    try:
        load_world(args.map)
        log = None if args.quiet else (lambda m: print(f"  {m}", file=sys.stderr, flush=True))
        orc = get(args.map, args.start, args.overrides, args.config, use_cache=not args.no_cache, log=log)
    except (ConfigError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    src = "cached" if orc.get("cached") else f"computed in {orc['compute_s']:.1f} s"
    print(f"{orc['map']} start {orc['start']}: d_oracle {orc['d_oracle']:.1f} m "
          f"({len(orc['viewpoints'])} viewpoints, coverage {100 * orc['coverage']:.1f} % of "
          f"{orc['reachable_cells']} reachable cells; A* legs {orc['d_astar']:.1f} m; {src})")
    for note in orc.get("notes", []):
        print(f"  note: {note}")
    if args.out:
        write_json_atomic(Path(args.out), orc)
    if args.png:
        render(orc, args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
