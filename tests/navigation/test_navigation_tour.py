"""`tour` on hand-made grids: clusters, the open asymmetric TSP, viewpoints that see, the termination rule,
replanning; and what every map-based planner shares now: the relaxed clearance ladder down to the safety
radius, and the worth threshold."""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_navigation_target import box_room, fine_grid  # noqa: E402

from quadscout.services.navigation import make_navigator, visibility  # noqa: E402
from quadscout.services.navigation.navgrid import build_navgrid  # noqa: E402
from quadscout.services.navigation.params import TargetParams, TourParams  # noqa: E402
from quadscout.services.navigation.target import clearance_levels, plan_home, worth_threshold  # noqa: E402
from quadscout.services.navigation.tour import open_tsp, split_cluster  # noqa: E402


def held_karp(C: np.ndarray) -> float:
    """The exact open path from node 0 over all nodes (dynamic programming over subsets)."""
    n = C.shape[0]
    best = {(1 << j, j): C[0, j] for j in range(1, n)}
    for size in range(2, n):
        for subset in itertools.combinations(range(1, n), size):
            mask = sum(1 << j for j in subset)
            for j in subset:
                prev = mask & ~(1 << j)
                best[(mask, j)] = min(best[(prev, k)] + C[k, j] for k in subset if k != j)
    full = sum(1 << j for j in range(1, n))
    return min(best[(full, j)] for j in range(1, n))


def test_open_tsp_is_exact_when_small_and_close_when_not():
    rng = np.random.default_rng(1)
    for n in (2, 5, 8):
        P = rng.uniform(0, 30, (n, 2))
        C = np.hypot(*(P[:, None] - P[None]).transpose(2, 0, 1)) + rng.uniform(0, 2, (n, n))  # asymmetric
        order = open_tsp(C)
        assert sorted(order) == list(range(1, n))
        cost = C[0, order[0]] + sum(C[a, b] for a, b in zip(order, order[1:], strict=False))
        assert cost == pytest.approx(held_karp(C))
    P = rng.uniform(0, 30, (12, 2))
    C = np.hypot(*(P[:, None] - P[None]).transpose(2, 0, 1))
    order = open_tsp(C)
    cost = C[0, order[0]] + sum(C[a, b] for a, b in zip(order, order[1:], strict=False))
    assert sorted(order) == list(range(1, 12)) and cost <= 1.1 * held_karp(C)
    assert open_tsp(C) == order  # deterministic: no time limit


def test_clusters_are_split_to_fit_one_view():
    line = np.column_stack([np.arange(0.0, 12.0, 0.5), np.zeros(24)])
    parts = split_cluster(line, 4.0)
    assert sum(len(p) for p in parts) == 24 and len(parts) >= 3
    for p in parts:
        pts = line[p]
        assert 2 * np.max(np.hypot(*(pts - pts.mean(axis=0)).T)) <= 4.0


def two_openings() -> list[str]:
    """A 24 x 8 m room (0.5 m cells), unknown beyond a 3 m opening at each end."""
    rows = box_room(48, 16)
    rows = ["?" * 6 + (r[:1].replace("#", "?") if 5 <= i <= 10 else r[:1]) + r[1:-1]
            + (r[-1:].replace("#", "?") if 5 <= i <= 10 else r[-1:]) + "?" * 6 for i, r in enumerate(rows)]
    return rows


def test_tour_goes_to_a_viewpoint_that_sees_the_frontier_and_prefers_ahead():
    spec, occ = fine_grid(two_openings())
    nav_grid = build_navgrid(spec, occ)
    for yaw, side in ((0.0, +1), (math.pi, -1)):
        nav = make_navigator("tour", TourParams(yaw_cost=3.0))
        d = nav.update(spec, occ, (15.25, 4.25, yaw), None, 0.0)  # the middle of the room
        assert d.action == "goal", d.reason
        x, y = d.goal.destination
        assert side * (x - 15.25) > 0, (yaw, x)  # the equal clusters: the one ahead first (yaw cost)
        # the viewpoint has the opening in its line of sight
        v = visibility.visible_within(nav_grid, x, y, 6.0)
        assert (v & nav_grid.unknown).sum() >= 8
        assert len(nav.last_plan["tour"]) == 2  # one viewpoint per opening


def test_tour_replans_when_its_viewpoint_is_seen_and_ends_when_nothing_is_worth_it():
    rows = two_openings()
    spec, occ = fine_grid(rows)
    nav = make_navigator("tour", TourParams())
    d = nav.update(spec, occ, (15.25, 4.25, 0.0), None, 0.0)
    first = d.goal.destination
    # the east opening becomes known (closed by a wall) before the vehicle gets there: replan at once
    east = [r[: len(r) - 7] + "#" + "." * 6 for r in rows]
    spec2, occ2 = fine_grid(east)
    d = nav.update(spec2, occ2, (16.25, 4.25, 0.0), None, 1.0)
    assert d.action == "goal" and d.goal.destination[0] < 15.25 and d.goal.destination != first
    # both ends known: done, with a reason
    closed = ["#" * 7 + r[7:] for r in east]
    spec3, occ3 = fine_grid(closed)
    d = nav.update(spec3, occ3, (10.25, 4.25, math.pi), None, 2.0)
    assert d.action == "done" and "no frontier worth a visit" in d.reason
    assert nav.status().state == "done"


def test_a_viewpoint_that_sees_nothing_new_once_reached_is_dropped_not_flown_to_for_ever():
    # The map never changes (what the viewpoints were to see cannot be seen from them): a reached viewpoint
    # is not flown to again at every update; after max_tries newer maps it is dropped, the next goal is
    # min_discover_distance / 2 from every dropped one, and the exploration ends in a bounded number of goals.
    spec, occ = fine_grid(two_openings())
    p = TourParams()
    nav = make_navigator("tour", p)
    d = nav.update(spec, occ, (15.25, 4.25, 0.0), None, 0.0)
    stamp, goals = 0.0, []
    for _ in range(400):
        if d.action == "done":
            break
        if d.action == "goal":
            dest = d.goal.destination
            assert all(math.dist(dest, xy) >= p.min_discover_distance / 2 for xy, _ in nav.dropped)
            goals.append(dest)
            stamp += 1.0  # flown there
            d = nav.update(None, None, (*dest, 0.0), "DestinationReached", stamp, d.goal.id)
            if d.action == "wait":
                assert "at the viewpoint" in d.reason  # the map of its arrival is not yet in
                stamp += 0.1
                assert nav.update(None, None, (*dest, 0.0), None, stamp).action == "wait"  # no plan between maps
            continue
        stamp += 0.5
        d = nav.update(spec, occ, (*goals[-1], 0.0), None, stamp)  # a newer map, the same as before
    assert d.action == "done", (d, goals)
    assert len(goals) < 60 and len(nav.dropped) >= 2  # both openings' viewpoints, each dropped
    assert max(goals.count(g) for g in goals) <= p.max_tries + 1


def test_worth_threshold_is_relative_to_what_is_mapped():
    spec, occ = fine_grid(box_room(40, 40))
    nav = build_navgrid(spec, occ)
    p = TargetParams(min_worth_cells=8, min_worth_fraction=0.015)
    assert worth_threshold(nav, p) == pytest.approx(0.015 * nav.free.sum())  # 1444 free cells: 21.7
    small = build_navgrid(*fine_grid(box_room(10, 10)))
    assert worth_threshold(small, p) == 8.0
    assert worth_threshold(nav, TargetParams(min_worth_cells=0)) == 0.0  # the thesis's rule


def pillars(spacing: float = 2.6) -> tuple:
    """A 20 x 10 m room with a row of 0.5 m pillars across it at x = 10, `spacing` m apart (centres):
    the gaps are narrower than the thesis's 2.5 m clearance square."""
    from quadscout.common.grids import GridSpec

    spec = GridSpec(0.0, 0.0, 0.05, 400, 200)
    occ = np.zeros(spec.shape, np.int8)
    occ[:2, :] = occ[-2:, :] = 100
    occ[:, :2] = occ[:, -2:] = 100
    iy, ix = np.mgrid[0:200, 0:400]
    x, y = (ix + 0.5) * 0.05, (iy + 0.5) * 0.05
    for yc in np.arange(0.7, 10.0, spacing):
        occ[(x - 10.0) ** 2 + (y - yc) ** 2 < 0.25**2] = 100
    return spec, occ


def test_the_clearance_ladder_ends_at_the_safety_radius():
    spec, occ = pillars()
    nav = build_navgrid(spec, occ)
    p = TargetParams()
    levels = clearance_levels(nav, p, every_step=True)
    assert [lv.name for lv in levels] == ["clearance 2", "clearance 1", "0.55 m"]
    clear = nav.clearance_m()
    assert np.all(clear[levels[-1].passable] >= 0.55 - 1e-9)
    # the way home between the pillars: none at the thesis's clearance, one on the last level, keeping the
    # safety radius on every straight leg (sampled against the pillars' true position)
    wps = plan_home(p, nav, (3.0, 5.0), (17.0, 5.0))
    assert wps is not None and wps[-1] == (17.0, 5.0)
    pts = [(3.0, 5.0), *wps]
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        for t in np.linspace(0, 1, 100):
            x, y = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
            d = min(math.hypot(x - 10.0, y - yc) - 0.25 for yc in np.arange(0.7, 10.0, 2.6))
            assert d >= 0.55 - 0.36, (x, y, d)  # cell centres keep 0.55 m; between them at most half a
            # cell's diagonal less
    # gaps too narrow for the vehicle (1.0 m between pillars): no way home, rather than one through them
    spec, occ = pillars(1.5)
    assert plan_home(p, build_navgrid(spec, occ), (3.0, 5.0), (17.0, 5.0)) is None


def test_kernels_keep_the_one_signature_their_warm_up_compiled():
    """A call with another array layout or dtype would compile a second numba kernel (1-2 s) inside a planner
    step: the first plan of a mission would block navigation's loop. Column slices, int32 cells, a non-bool
    grid and no cell costs must all reach the signatures warm_up compiled."""
    from quadscout.common.grids import GridSpec
    from quadscout.services.navigation import astar as astar_mod

    visibility.warm_up()
    astar_mod.warm_up()
    kernels = (visibility._cluster_kernel, astar_mod._astar_kernel, astar_mod._dijkstra_kernel)
    before = [len(k.signatures) for k in kernels]
    occ = np.zeros((40, 40), np.int8)
    occ[:, 20] = 100
    nav = build_navgrid(GridSpec(0.0, 0.0, 0.05, 40, 40), occ, 0.5)
    cells = np.array([[1, 1], [2, 3]], np.int64)  # a column of it is a strided view
    labels = np.full(nav.spec.shape, -1)
    labels[0, 0] = 0
    visibility.cluster_views(nav, labels, 1, 1.0, 1.0, 0.9, cells[:, 0], cells[:, 1])
    grid = np.ones((6, 9), np.uint8)[:, ::2]  # not bool, not contiguous
    astar_mod.astar(grid, (np.int32(0), 0), (4, 5))
    astar_mod.dijkstra(grid, (0, 0), True, np.ones((6, 9))[:, ::2])
    assert [len(k.signatures) for k in kernels] == before == [1, 1, 1]
