"""Target-based navigation on hand-made grids: navigation grid, FindOpenSpaces, isFlyable, A*, the planner."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest
from scipy.sparse import lil_matrix
from scipy.sparse.csgraph import shortest_path

from quadscout.common.grids import GridSpec
from quadscout.services.navigation import make_navigator, visibility
from quadscout.services.navigation.astar import SQRT2, air_distance, astar, dijkstra, turning_points
from quadscout.services.navigation.navgrid import build_navgrid
from quadscout.services.navigation.params import ALGORITHMS, FrontierParams, NavigationParams, TargetParams
from quadscout.services.navigation.target import Point, find_open_spaces, information_gain, is_flyable

FINE = 0.05
K = 10  # mapper cells per navigation cell at 0.5 m


def fine_grid(rows: list[str], origin=(0.0, 0.0)) -> tuple[GridSpec, np.ndarray]:
    """A mapper grid (0.05 m) from an ASCII picture of 0.5 m cells, top row = largest y. '.' free (0), '#'
    occupied (100), '?' unknown (-1), 'h' half seen (top half of its mapper cells free)."""
    rows = rows[::-1]
    H, W = len(rows), len(rows[0])
    occ = np.full((H * K, W * K), -1, dtype=np.int8)
    for iy, row in enumerate(rows):
        for ix, ch in enumerate(row):
            block = occ[iy * K : (iy + 1) * K, ix * K : (ix + 1) * K]
            if ch == ".":
                block[:] = 0
            elif ch == "#":
                block[:] = 100
            elif ch == "h":
                block[K // 2 :, :] = 0
    return GridSpec(origin[0], origin[1], FINE, W * K, H * K), occ


def box_room(w: int, h: int, fill: str = ".") -> list[str]:
    return ["#" * w] + ["#" + fill * (w - 2) + "#" for _ in range(h - 2)] + ["#" * w]


# ------------------------------------------------------------------------------------------ navigation grid


def test_navgrid_classification_and_whole_map_coverage():
    spec = GridSpec(-3.0, 2.0, FINE, 23, 20)  # width not a multiple of 10: padded, still covered
    occ = np.full(spec.shape, -1, dtype=np.int8)
    occ[0:10, 0:10] = 0  # block (0, 0): all free
    occ[0:10, 10:20] = 0
    occ[3, 14] = 90  # one occupied mapper cell makes block (1, 0) occupied
    occ[10:20, 0:6] = 0  # block (0, 1): 60 % free -> free
    occ[10:20, 10:14] = 10  # block (1, 1): 40 % free -> unknown
    nav = build_navgrid(spec, occ)
    assert nav.spec == GridSpec(-3.0, 2.0, 0.5, 3, 2)
    assert nav.free[0, 0] and nav.occupied[0, 1] and nav.free[1, 0] and nav.unknown[1, 1]
    assert nav.unknown[0, 2] and nav.unknown[1, 2]  # the padded edge blocks
    assert (nav.free.astype(int) + nav.occupied + nav.unknown == 1).all()
    # a big map is covered whole: no 256 x 256 limit
    big = GridSpec(0.0, 0.0, FINE, 3000, 2600)
    nav = build_navgrid(big, np.zeros(big.shape, dtype=np.int8))
    assert nav.spec.shape == (260, 300) and nav.free.all()


def test_navgrid_rejects_a_mismatched_array():
    with pytest.raises(ValueError):
        build_navgrid(GridSpec(0, 0, FINE, 10, 10), np.zeros((10, 11), dtype=np.int8))


# --------------------------------------------------------------------------------------------- FindOpenSpaces


def test_open_spaces_respect_clearance():
    spec, occ = fine_grid(box_room(20, 12))
    nav = build_navgrid(spec, occ)
    p = TargetParams(min_worth_cells=0, min_clearance_for_open_space=2)
    pts = find_open_spaces(nav, p, [], [])
    assert pts
    for x, y in pts:
        ix, iy = nav.cell_of(x, y)
        assert nav.free[iy - 2 : iy + 3, ix - 2 : ix + 3].all()  # the (2a+1)^2 square is free
        # two cells from the wall at least: wall cells are 0 and 19 / 0 and 11
        assert 3 <= ix <= 16 and 3 <= iy <= 8


def test_open_spaces_keep_min_distance_from_visited_to_visit_and_each_other():
    spec, occ = fine_grid(box_room(40, 30))
    nav = build_navgrid(spec, occ)
    p = TargetParams(min_worth_cells=0)
    visited, to_visit = [(5.25, 5.25)], [(15.25, 10.25)]
    pts = find_open_spaces(nav, p, visited, to_visit)
    assert len(pts) >= 5
    others = visited + to_visit
    for i, a in enumerate(pts):
        for b in others + pts[:i]:
            assert math.hypot(a[0] - b[0], a[1] - b[1]) >= p.min_discover_distance - 1e-9
    # the rule is not vacuous: without the lists, points are added near those places
    pts0 = find_open_spaces(nav, p, [], [])
    assert min(math.hypot(a[0] - 5.25, a[1] - 5.25) for a in pts0) < p.min_discover_distance


def test_worth_visiting_rule():
    # an enclosed, fully seen room: nothing left to see, no point (the thesis's rule, min_worth_cells=0,
    # adds some)
    spec, occ = fine_grid(box_room(20, 12))
    nav = build_navgrid(spec, occ)
    assert find_open_spaces(nav, TargetParams(), [], []) == []
    assert find_open_spaces(nav, TargetParams(min_worth_cells=0), [], [])
    # an opening to unknown space: points near the frontier, none far from it
    rows = box_room(30, 12)
    rows = [r[:-1] + ("?" if 3 <= i <= 8 else r[-1]) for i, r in enumerate(rows)]
    rows = [r + "?" * 5 for r in rows]
    spec, occ = fine_grid(rows)
    nav = build_navgrid(spec, occ)
    pts = find_open_spaces(nav, TargetParams(), [], [])
    assert pts and all(x >= (29 - 8) * 0.5 - 0.5 for x, _ in pts)  # within worth_radius (4 m) of the frontier
    # unknown space behind a wall is not in sight: a closed room next to unknown has nothing to see
    rows = [r + "?" * 5 for r in box_room(20, 12)]
    spec, occ = fine_grid(rows)
    assert find_open_spaces(build_navgrid(spec, occ), TargetParams(), [], []) == []
    # free cells not yet seen well count with what is still unknown of them (here 1/2 each)
    rows = box_room(20, 12)
    for r in (4, 5, 6):
        rows[r] = rows[r][:8] + "hhhhh" + rows[r][13:]
    spec, occ = fine_grid(rows)
    nav = build_navgrid(spec, occ)
    assert nav.free[6, 10] and nav.known_fraction[6, 10] == 0.5
    gain = information_gain(nav, 4.0, 0.9)
    assert gain.max() == pytest.approx(7.5)  # all 15 half-seen cells in sight of the best cells
    p = TargetParams(min_worth_cells=8)
    assert find_open_spaces(nav, p, [], []) == []  # 7.5 < 8: not worth a visit
    p = TargetParams(min_worth_cells=6)
    pts = find_open_spaces(nav, p, [], [])
    assert pts and all(gain[nav.cell_of(x, y)[1], nav.cell_of(x, y)[0]] >= 6 for x, y in pts)


def test_a_wall_hides_what_is_behind_it():
    # two corridors side by side, one wall between: the east one is unknown at its north end. A viewpoint
    # in the west corridor, next to it, sees none of it; one in the east corridor does.
    grid = np.full((20, 11), "#")
    grid[1:19, 1:5] = "."  # west corridor, ix 1..4
    grid[1:19, 6:10] = "."  # east corridor, ix 6..9
    grid[13:19, 6:10] = "?"  # its north end not seen yet
    grid[19, 6:10] = "?"
    grid[0, 5] = grid[0, 1] = "."
    grid[1, 5] = "."  # a door at the south end joins them
    rows = ["".join(r) for r in grid[::-1]]
    spec, occ = fine_grid(rows)
    nav = build_navgrid(spec, occ)
    gain = information_gain(nav, 4.0, 0.9)
    assert gain[12, 3] == 0.0  # west of the wall, 0.5 m from the unknown: sees nothing of it
    assert gain[12, 8] >= 8.0  # east corridor, below the unknown end
    v = visibility.visible_within(nav, *nav.centre_of(3, 12), 4.0)
    assert v[12, 3] and not v[12, 8] and not v[14, 7]
    # FindOpenSpaces: a visited point west of the wall does not stop a point in the east corridor 1.5 m away
    p = TargetParams(min_worth_cells=4, clearance_for_open_space=1, min_clearance_for_open_space=1,
                     safety_radius=0.5)
    pts = find_open_spaces(nav, p, [nav.centre_of(3, 11)], [], gain=gain)
    assert any(nav.cell_of(x, y)[0] >= 6 and math.dist((x, y), nav.centre_of(3, 11)) < 4.0 for x, y in pts)


def corridor_with_pocket(pocket_from: int) -> tuple[list[str], tuple[int, int]]:
    """A corridor (5 cells, 2.5 m, across) with an unseen pocket off its south side, 5 cells wide from ix
    pocket_from, 9 deep; and the visited cell (ix, iy) in the corridor at ix 9."""
    rows = ["#" * 20] + ["#" + "." * 18 + "#"] * 5
    pocket = "#" * (pocket_from - 1) + "#" + "?" * 5 + "#" * (20 - pocket_from - 5)
    rows += [pocket] * 9 + ["#" * 20]
    return rows, (9, 12)


def test_a_point_at_a_bend_does_not_stand_for_the_passage_it_cannot_see_into():
    # visited at ix 9 in the corridor; the pocket's mouth 1.5 m east of it, its inside hidden behind the
    # pocket's west wall. A point over the mouth sees into it: added, though 2-3 m from the visited point.
    # With the pocket right below the visited point, the visited point sees into it, and stands for it.
    p = TargetParams(clearance_for_open_space=1, min_clearance_for_open_space=1, safety_radius=0.5)
    rows, v = corridor_with_pocket(pocket_from=12)
    spec, occ = fine_grid(rows)
    nav = build_navgrid(spec, occ)
    visited = nav.centre_of(*v)
    seen_from_visited = visibility.visible_within(nav, *visited, 8.0)
    assert nav.unknown[3, 14] and not seen_from_visited[3, 14]  # the pocket's far end is out of its sight
    pts = find_open_spaces(nav, p, [visited], [])
    near = [xy for xy in pts if math.dist(xy, visited) < p.min_discover_distance]
    assert near  # by the mouth (east of the visited point), and each sees into the pocket where it cannot
    for xy in near:
        assert xy[0] >= visited[0] + 0.5
        own = visibility.visible_within(nav, *xy, p.worth_radius) & nav.unknown & ~seen_from_visited
        assert own.sum() >= 8
    rows, v = corridor_with_pocket(pocket_from=7)  # the pocket ix 7..11, below the visited point
    spec, occ = fine_grid(rows)
    nav = build_navgrid(spec, occ)
    visited = nav.centre_of(*v)
    pts = find_open_spaces(nav, p, [visited], [])
    assert not [xy for xy in pts if math.dist(xy, visited) < p.min_discover_distance]


def test_expected_information_counts_each_cell_once_and_stops_at_walls():
    spec, occ = fine_grid(["#######", "#?????#", "#.....#", "#.....#", "#######"])
    nav = build_navgrid(spec, occ)
    g = visibility.expected_information(nav, 10.0, 0.9)
    assert g[2, 3] == pytest.approx(5.0)  # the five unknown cells, each once; not the walls, not beyond
    labels = np.where(nav.unknown & (np.arange(7)[None, :] < 4), 0, np.where(nav.unknown, 1, -1))
    info, counts = visibility.cluster_views(nav, labels, 2, 10.0, 10.0, 0.9, np.array([2]), np.array([3]))
    assert info[0] == pytest.approx(5.0) and counts[0].tolist() == [3, 2]  # ix 1-3 and 4-5
    # the radii (cell centres within): 0.5 m holds the cell above; 1.0 m that one and its two neighbours
    info, counts = visibility.cluster_views(nav, labels, 2, 0.5, 1.0, 0.9, np.array([2]), np.array([3]))
    assert info[0] == pytest.approx(1.0) and counts[0].tolist() == [2, 1]


# ------------------------------------------------------------------------------------------------- isFlyable


def test_is_flyable_clear_and_blocked_lines_and_clearance():
    rows = box_room(30, 16)
    rows[8] = rows[8][:14] + "#" + rows[8][15:]  # a single post in the middle (row 8 from the top = iy 7)
    spec, occ = fine_grid(rows)
    nav = build_navgrid(spec, occ)
    p2, p0 = nav.passable(2), nav.passable(0)
    assert nav.occupied[7, 14]
    # straight through the post: blocked at any clearance
    assert not is_flyable(nav, (3.25, 3.75), (11.25, 3.75), p0, 1.0 / 8)
    # 1 m beside the post (2 cells): clear with no clearance, blocked with clearance 2
    assert is_flyable(nav, (3.25, 4.75), (11.25, 4.75), p0, 1.0 / 8)
    assert not is_flyable(nav, (3.25, 4.75), (11.25, 4.75), p2, 1.0)
    # far from it: clear with clearance 2
    assert is_flyable(nav, (3.25, 1.75), (11.25, 1.75), p2, 1.0)
    # into the wall / out of the grid
    assert not is_flyable(nav, (3.25, 1.75), (3.25, -2.0), p0, 0.25)
    assert not is_flyable(nav, (3.25, 1.75), (40.0, 1.75), p0, 0.25)


def test_is_flyable_sampling_every_step():
    # a thin wall between two samples 1 m apart is missed by 1 m sampling at clearance 0, found at 0.125 m:
    # the planner shrinks the step with the clearance for that reason
    rows = box_room(30, 8)
    rows[3] = rows[3][:10] + "#" + rows[3][11:]
    rows[4] = rows[4][:10] + "#" + rows[4][11:]
    spec, occ = fine_grid(rows)
    nav = build_navgrid(spec, occ)
    p0 = nav.passable(0)
    a, b = (4.6, 2.0), (7.25, 2.0)  # samples at 5.6, 6.6, 7.25: the wall cell spans x 5.0 .. 5.5
    assert is_flyable(nav, a, b, p0, 1.0)
    assert not is_flyable(nav, a, b, p0, 0.125)
    nav_ = make_navigator("target", TargetParams())
    nav_.update(spec, occ, (4.6, 2.0, 0.0))
    assert not nav_.flyable(a, b, 0)


# ------------------------------------------------------------------------------------------------------- A*


def graph_distances(passable: np.ndarray, diagonal: bool) -> np.ndarray:
    """All-pairs shortest path lengths with the same move rules, by scipy's csgraph (independent solver)."""
    h, w = passable.shape
    g = lil_matrix((h * w, h * w))
    for y in range(h):
        for x in range(w):
            if not passable[y, x]:
                continue
            for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
                nx, ny = x + dx, y + dy
                if not (0 <= nx < w and 0 <= ny < h) or not passable[ny, nx]:
                    continue
                if dx and dy:
                    if not diagonal or not (passable[y, nx] and passable[ny, x]):
                        continue
                    c = SQRT2
                else:
                    c = 1.0
                g[y * w + x, ny * w + nx] = c
                g[ny * w + nx, y * w + x] = c
    return shortest_path(g.tocsr(), directed=False)


MAZE = [
    "S.#.......",
    ".##.#####.",
    "....#...#.",
    "###.#.#.#.",
    "....#.#...",
    ".####.###.",
    "......#..G",
]


def maze() -> tuple[np.ndarray, tuple[int, int], tuple[int, int]]:
    rows = MAZE
    passable = np.array([[c != "#" for c in r] for r in rows])
    find = lambda ch: next((x, y) for y, r in enumerate(rows) for x, c in enumerate(r) if c == ch)  # noqa: E731
    return passable, find("S"), find("G")


@pytest.mark.parametrize("diagonal", [True, False])
def test_astar_is_optimal_on_a_maze(diagonal):
    passable, s, g = maze()
    path, cost = astar(passable, s, g, diagonal)
    d = graph_distances(passable, diagonal)
    w = passable.shape[1]
    assert cost == pytest.approx(d[s[1] * w + s[0], g[1] * w + g[0]])
    assert path[0] == s and path[-1] == g
    steps = 0.0
    for (x0, y0), (x1, y1) in zip(path, path[1:], strict=False):
        assert passable[y1, x1] and max(abs(x1 - x0), abs(y1 - y0)) == 1
        if not diagonal:
            assert abs(x1 - x0) + abs(y1 - y0) == 1
        steps += math.hypot(x1 - x0, y1 - y0)
    assert steps == pytest.approx(cost)
    dist, _ = dijkstra(passable, s, diagonal)
    assert dist[g[1], g[0]] == pytest.approx(cost)


def test_astar_no_path_and_blocked_goal():
    passable = np.ones((5, 7), dtype=bool)
    passable[:, 3] = False
    assert astar(passable, (0, 2), (6, 2)) is None
    assert astar(passable, (0, 2), (3, 2)) is None  # the goal itself is not passable
    assert astar(passable, (0, 2), (0, 2)) == ([(0, 2)], 0.0)


def test_astar_diagonal_rule_no_corner_cutting():
    # two obstacles touching by a corner: the diagonal between them is not allowed
    passable = np.ones((4, 4), dtype=bool)
    passable[1, 2] = False
    passable[2, 1] = False
    path, cost = astar(passable, (1, 1), (2, 2))
    assert cost > SQRT2 + 1e-9  # it goes around: no squeeze between the two corners
    path, cost = astar(np.ones((4, 4), dtype=bool), (0, 0), (3, 3))
    assert cost == pytest.approx(3 * SQRT2)  # in the open it does use diagonals


def test_astar_heuristic_is_admissible():
    rng = np.random.default_rng(3)
    passable = rng.random((12, 12)) > 0.3
    d = graph_distances(passable, True)
    w = passable.shape[1]
    ys, xs = np.nonzero(passable)
    for gx, gy in list(zip(xs, ys, strict=True))[:10]:
        for nx, ny in zip(xs, ys, strict=True):
            true = d[ny * w + nx, gy * w + gx]
            if np.isfinite(true):
                assert air_distance((nx, ny), (gx, gy)) <= true + 1e-9


def test_turning_points_keep_the_path():
    path = [(0, 0), (1, 0), (2, 0), (3, 1), (4, 2), (4, 3)]
    assert turning_points(path) == [(2, 0), (4, 2), (4, 3)]


# ------------------------------------------------------------------------------------------------ the planner


def l_shaped() -> list[str]:
    """A room (bottom, 14 m x 4.5 m) and a corridor (4.5 m wide) going up from its right end: the far end of
    the corridor is not in line of sight from the room's left."""
    grid = np.full((22, 30), "#")
    grid[1:10, 1:29] = "."  # [iy, ix], iy = 0 at the bottom
    grid[10:21, 20:29] = "."
    return ["".join(r) for r in grid[::-1]]


START = (2.75, 2.75)
CORRIDOR_END = (12.25, 9.25)


def test_first_goal_from_the_start_and_status_counts():
    spec, occ = fine_grid(l_shaped())
    nav = make_navigator("target", TargetParams(min_worth_cells=0))
    d = nav.update(spec, occ, (*START, 0.0), None, 0.0)
    assert d.action == "goal" and d.goal.mode == "straight" and d.goal.waypoints == [d.goal.destination]
    st = nav.status()
    assert st.state == "exploring" and st.visited == 1 and st.to_visit >= 2 and st.goals == 1
    # the nearest point is the one chosen
    dx = [math.hypot(x - START[0], y - START[1]) for x, y in nav.to_visit]
    assert math.hypot(d.goal.destination[0] - START[0], d.goal.destination[1] - START[1]) == pytest.approx(
        min(dx)
    )
    # a status about another goal is ignored, DestinationNotReached changes nothing
    assert nav.update(None, None, (*START, 0.0), "DestinationReached", 1.0, goal_id=99).action == "continue"
    assert nav.update(None, None, (*START, 0.0), "DestinationNotReached", 1.0).action == "continue"
    assert nav.status().visited == 1


def test_astar_path_then_shortcut():
    spec, occ = fine_grid(l_shaped())
    # min_discover_distance 100 m: the point set by hand is the only one
    nav = make_navigator("target", TargetParams(min_worth_cells=0, min_discover_distance=100.0))
    # the only point is up the corridor, not flyable from the room's far left
    target = CORRIDOR_END
    nav.s.to_visit = [Point(target)]
    d = nav.update(spec, occ, (*START, 0.0), None, 1.0)
    assert d.action == "goal" and d.goal.mode == "astar" and len(d.goal.waypoints) >= 2
    assert d.goal.waypoints[-1] == target
    for a, b in zip([START, *d.goal.waypoints], d.goal.waypoints, strict=False):
        assert nav.flyable(a, b, 0)  # every leg is clear
    # on the way, the vehicle is at a place from which the destination is flyable: fly straight
    d2 = nav.update(spec, occ, (12.25, 3.25, 0.0), None, 2.0)
    assert d2.action == "goal" and d2.goal.mode == "shortcut" and d2.goal.waypoints == [target]
    # without the shortcut, it keeps the A* path
    nav2 = make_navigator(
        "target", TargetParams(min_worth_cells=0, min_discover_distance=100.0, shortcut=False)
    )
    nav2.s.to_visit = [Point(target)]
    assert nav2.update(spec, occ, (*START, 0.0), None, 1.0).goal.mode == "astar"
    assert nav2.update(spec, occ, (12.25, 3.25, 0.0), None, 2.0).action == "continue"


def test_done_when_nothing_is_left_to_visit():
    spec, occ = fine_grid(box_room(20, 12))
    nav = make_navigator("target", TargetParams())
    d = nav.update(spec, occ, (5.0, 3.0, 0.0), None, 0.0)
    assert d.action == "done" and "no point left" in d.reason
    st = nav.status()
    assert st.state == "done" and st.visited == 1 and st.to_visit == 0 and st.dropped == 0
    assert nav.update(spec, occ, (5.0, 3.0, 0.0), None, 1.0).action == "done"  # stays done
    # the reached destination is visited and the loop ends
    nav = make_navigator("target", TargetParams(min_worth_cells=0))
    d = nav.update(spec, occ, (1.5, 1.5, 0.0), None, 0.0)
    goals = 0
    while d.action == "goal":
        goals += 1
        assert goals < 20
        dest = d.goal.destination
        d = nav.update(spec, occ, (*dest, 0.0), "DestinationReached", float(goals), d.goal.id)
    assert d.action == "done" and nav.status().visited == goals + 1


def test_no_map_waits():
    nav = make_navigator("target", None)
    d = nav.update(None, None, (0.0, 0.0, 0.0), "DestinationReached", 0.0)
    assert d.action == "wait" and d.status.state == "waiting"


def test_unreachable_point_is_dropped_after_bounded_tries():
    # two rooms with no door; the right one is open to unknown space (a frontier) so it is worth visiting
    rows = box_room(30, 12)
    rows = [r[:14] + "#" + r[15:] for r in rows]
    rows = [r[:-1] + ("?" if 3 <= i <= 8 else r[-1]) + "?" * 4 for i, r in enumerate(rows)]
    spec, occ = fine_grid(rows)
    p = TargetParams(max_tries=3, retry_interval=2.0)
    nav = make_navigator("target", p)
    actions = []
    for k in range(40):
        d = nav.update(spec, occ, (2.25, 2.25, 0.0), None, k * 0.5)
        actions.append(d.action)
        if d.action == "done":
            break
    assert actions[-1] == "done" and "goal" not in actions
    assert len(actions) <= 3 * 4 + 2  # 3 tries, one every 2 s at 2 Hz
    st = nav.status()
    assert st.dropped >= 1 and st.to_visit == 0
    assert all("no path (3 tries)" in reason for _, reason in nav.dropped)
    # a dropped point is not found again
    assert nav.update(spec, occ, (2.25, 2.25, 0.0), None, 100.0).action == "done"


def test_flight_failures_and_timeouts_drop_a_point():
    spec, occ = fine_grid(l_shaped())
    p = TargetParams(min_worth_cells=0, max_tries=2, goal_timeout_min=10.0, goal_timeout_speed=1.0)
    nav = make_navigator("target", p)
    d = nav.update(spec, occ, (*START, 0.0), None, 0.0)
    first = d.goal.destination
    d = nav.update(None, None, (*START, 0.0), "DestinationFailed", 1.0, d.goal.id)
    assert d.action == "goal" and d.goal.destination == first  # tried again: still the nearest
    assert d.goal.deadline == pytest.approx(1.0 + 10.0 + d.goal.path_length)
    d = nav.update(spec, occ, (*START, 0.0), None, d.goal.deadline + 0.1)  # timeout: second failure
    assert first in [xy for xy, _ in nav.dropped]
    assert "goal timeout (2 tries)" in dict(nav.dropped)[first]
    assert d.action == "goal" and d.goal.destination != first


def test_frontier_planner_prefers_gain_and_replans_when_blocked():
    rows = box_room(40, 12)
    rows = [r[:-1] + ("?" if 3 <= i <= 8 else r[-1]) + "?" * 4 for i, r in enumerate(rows)]
    spec, occ = fine_grid(rows)
    nav = make_navigator("frontier", FrontierParams())
    d = nav.update(spec, occ, (2.25, 2.75, 0.0), None, 0.0)
    assert d.action == "goal" and d.goal.destination[0] > 14.0  # goes towards the frontier on the right
    # an obstacle appears across the straight line: the planner replans at once, around it (through the
    # 1.5 m gap it leaves, whose middle cell keeps 0.75 m, more than the 0.55 m safety radius)
    dest = d.goal.destination
    occ2 = occ.copy()
    ix0 = int(10.0 / FINE)
    occ2[0 : int(4.0 / FINE), ix0 : ix0 + 4] = 100
    d2 = nav.update(spec, occ2, (3.25, 2.75, 0.0), None, 1.0)
    assert d2.action == "goal" and d2.goal.mode in ("path", "straight")
    prev = (3.25, 2.75)
    for w in d2.goal.waypoints:
        assert nav.flyable(prev, w, 0)
        prev = w
    assert math.hypot(d2.goal.destination[0] - dest[0], d2.goal.destination[1] - dest[1]) < 6.0


def test_params_defaults_are_the_thesis_values():
    p = TargetParams()
    assert (
        p.map_resolution,
        p.clearance_for_flight,
        p.clearance_for_open_space,
        p.min_discover_distance,
    ) == (0.5, 2, 2, 4.0)
    assert p.flyable_step == 1.0
    n = NavigationParams()
    assert n.algorithm == "target" and set(ALGORITHMS) >= {"target", "frontier", "wall", "opening"}
    alg = next(f for f in fields(NavigationParams) if f.name == "algorithm")
    assert alg.metadata["choices"] == ALGORITHMS
    for f in fields(TargetParams):
        assert "doc" in f.metadata, f.name
    with pytest.raises(ValueError):
        make_navigator("wall")


def test_relaxed_astar_goes_through_a_narrow_corridor_along_its_middle():
    # two rooms joined by a corridor 3 cells (1.5 m) wide: no path with the thesis's clearance 2
    grid = np.full((20, 40), "#")
    grid[1:19, 1:15] = "."
    grid[1:19, 25:39] = "."
    grid[9:12, 15:25] = "."  # corridor rows iy 9, 10, 11
    rows = ["".join(r) for r in grid[::-1]]
    spec, occ = fine_grid(rows)
    target = (16.25, 5.25)
    strict = make_navigator(
        "target", TargetParams(astar_relax_clearance=False, min_discover_distance=100.0, min_worth_cells=0)
    )
    strict.s.to_visit = [Point(target)]
    d = strict.update(spec, occ, (3.25, 5.25, 0.0), None, 0.0)
    assert d.action == "wait" and strict.s.to_visit[0].tries == 1
    nav = make_navigator("target", TargetParams(min_discover_distance=100.0, min_worth_cells=0))
    nav.s.to_visit = [Point(target)]
    d = nav.update(spec, occ, (3.25, 5.25, 0.0), None, 0.0)
    assert d.action == "goal" and d.goal.mode == "astar"
    wps = [(3.25, 5.25), *d.goal.waypoints]
    legs = [(a, b) for a, b in zip(wps, wps[1:], strict=False) if a[0] <= 7.75 and b[0] >= 12.25]
    assert len(legs) == 1  # one straight leg through the corridor, along its middle row (iy 10, y 5.25)
    (a, b) = legs[0]
    assert a[1] == pytest.approx(5.25) and b[1] == pytest.approx(5.25)


def test_destination_found_occupied_in_flight_is_abandoned():
    spec, occ = fine_grid(l_shaped())
    nav = make_navigator("target", TargetParams(min_worth_cells=0))
    d = nav.update(spec, occ, (*START, 0.0), None, 0.0)
    dest = d.goal.destination
    occ2 = occ.copy()
    ix, iy = spec.world_to_cell(*dest)
    occ2[int(iy) - 2 : int(iy) + 3, int(ix) - 2 : int(ix) + 3] = 100  # an obstacle right at the destination
    d2 = nav.update(spec, occ2, (*START, 0.0), None, 1.0)
    assert d2.action == "goal" and d2.goal.destination != dest
    assert dest not in nav.to_visit  # pruned: no longer open space
