"""The metrics on the thesis's four worlds through common.world (the ground truth the service will use)."""

import numpy as np
import pytest

from quadscout.common.world import DEFAULT_WALL_THICKNESS, load_world
from quadscout.services.metrics import MetricsAccumulator, MetricsParams, TruthGrids
from quadscout.services.metrics import coverage as cov

from ..worlds import room_walls, world_toml


@pytest.mark.parametrize("name", ["map1", "map1_obstacles", "map2", "map2_obstacles"])
def test_truth_grids_of_every_start(name):
    world = load_world(name)
    p = MetricsParams()
    for start in world.starts:
        tg = TruthGrids.from_world(world, (start.x, start.y), p)
        ix, iy = tg.spec.world_to_cell(start.x, start.y)
        assert tg.reachable[iy, ix]
        assert not (tg.reachable & tg.occupied).any()
        area = tg.reachable.sum() * p.coverage_resolution**2
        assert 0.75 * world.floor_area < area <= world.floor_area * 1.01


def test_a_map_that_equals_the_truth_scores_one_on_map1():
    world = load_world("map1")
    s = world.starts[0]
    tg = TruthGrids.from_world(world, (s.x, s.y))
    # the truth rendered as a mapper would publish it: 0.05 m cells, free/occupied known everywhere
    spec, occ = world.occupancy(0.05)
    grid = np.where(occ, 100, 0).astype(np.int8)
    acc = MetricsAccumulator(tg)
    assert acc.on_map(spec, grid, 1.0) > 0.99
    free, occm = cov.resample_map(spec, grid, tg.spec)
    iou = cov.map_iou(tg.occupied, tg.reachable, free, occm, 1)
    assert iou["occupied"] > 0.97 and iou["free"] > 0.97
    # an empty (all unknown) map covers nothing
    assert acc.on_map(spec, np.full_like(grid, -1), 2.0) == 0.0


def test_clearance_on_map1_exact_and_from_the_distance_transform():
    world = load_world("map1")
    s = world.starts[0]
    tg = TruthGrids.from_world(world, (s.x, s.y))
    assert tg.clearance is not None
    # the south wall's centre line is y = 0, 0.2 m thick: its face is at y = 0.1; partition 1 is at x = 7.5
    pts = np.array([[3.0, 1.1], [3.0, 2.0], [5.0, 4.0]])
    exact = MetricsAccumulator(tg).min_clearance(pts)
    assert exact == pytest.approx(1.0, abs=0.01)
    no_field = TruthGrids(tg.spec, tg.occupied, tg.reachable, tg.floor_area, tg.bounds)
    approx = MetricsAccumulator(no_field).min_clearance(pts)
    assert approx == pytest.approx(1.0, abs=0.1 + 1e-9)  # touching cells: up to one cell short


def test_clearance_at_the_vehicles_height_a_desk_below_is_no_obstacle(tmp_path):
    """A 10 x 6 m room with a 0.75 m desk (x 4..6, y 2..4). Over the desk's centre at 1.2 m the nearest solid
    reaching into the body's band (z +- 0.1 m) is a wall, ~2.9 m away (the desk is 0.35 m below the body); at
    0.6 m passing 0.3 m beside the desk it is the desk, 0.3 m; without heights (the truth slice at 0.5 m) the
    desk counts wherever the vehicle is."""
    path = tmp_path / "desk.toml"
    path.write_text(world_toml("desk", 60.0, room_walls(10.0, 6.0),
                               boxes=[{"center": [5.0, 3.0], "size": [2.0, 2.0], "height": 0.75}],
                               anchors={1: (0.5, 0.5, 2.0), 2: (9.5, 0.5, 2.0), 3: (9.5, 5.5, 1.0),
                                        4: (0.5, 5.5, 1.0)},
                               starts=[{"position": [1.0, 1.0]}]))
    world = load_world(path)
    tg = TruthGrids.from_world(world, (1.0, 1.0), MetricsParams(), body_half_height=0.1)
    acc = MetricsAccumulator(tg)
    over = np.array([[5.0, 3.0]])
    # the south and north walls' faces, 3 m from the centre line less half a wall
    assert abs(acc.min_clearance(over, np.array([1.2])) - (3.0 - DEFAULT_WALL_THICKNESS / 2)) < 0.06
    beside = np.array([[5.0, 4.3]])
    assert abs(acc.min_clearance(beside, np.array([0.6])) - 0.3) < 0.06
    assert acc.min_clearance(over) == 0.0
    # one sample low enough to reach the desk (its top at 0.75 m, the body's underside at 0.7 m) makes it count
    assert acc.min_clearance(np.vstack([over, over]), np.array([1.2, 0.8])) == 0.0
