"""The metrics on the thesis's four worlds through common.world (the ground truth the service will use)."""

import numpy as np
import pytest

from quadscout.common.world import load_world
from quadscout.services.metrics import MetricsAccumulator, MetricsParams, TruthGrids
from quadscout.services.metrics import coverage as cov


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
