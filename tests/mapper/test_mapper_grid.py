import math

import numpy as np

from quadscout.services.mapper.grid import MultiResGrid


def logit(p):
    return math.log(p / (1 - p))


def test_log_odds_of_one_ray():
    g = MultiResGrid(resolution=0.1, levels=1, size=4.0, centre=(0.0, 0.0), p_occupied=0.9, p_free=0.4)
    g.update((0.05, 0.05), np.array([1.05]), np.array([0.05]))  # a beam along +x from cell (20,20) to (30,20)
    lv = g.levels[0]
    ix0, iy0 = g.spec().world_to_cell(0.05, 0.05)
    row = lv.log_odds[iy0, :]
    assert np.allclose(row[ix0 : ix0 + 10], logit(0.4))  # sensor cell and the 9 cells after it: pass-through
    assert math.isclose(row[ix0 + 10], logit(0.9), rel_tol=1e-6)  # end cell: hit
    assert row[ix0 + 11] == 0.0 and math.isclose(
        lv.log_odds.sum(), 10 * logit(0.4) + logit(0.9), rel_tol=1e-5
    )
    assert math.isclose(lv.prob[iy0, ix0 + 10], 0.9, rel_tol=1e-6)
    # a second scan accumulates
    g.update((0.05, 0.05), np.array([1.05]), np.array([0.05]))
    assert math.isclose(lv.log_odds[iy0, ix0 + 10], 2 * logit(0.9), rel_tol=1e-6)


def test_one_update_per_cell_per_scan_and_hit_wins():
    g = MultiResGrid(resolution=0.1, levels=1, size=4.0, p_occupied=0.9, p_free=0.4)
    # two beams through the same cells; the second ends in a cell the first passed through
    g.update((0.05, 0.05), np.array([1.05, 0.55]), np.array([0.05, 0.05]))
    lv = g.levels[0]
    ix0, iy0 = g.spec().world_to_cell(0.05, 0.05)
    row = lv.log_odds[iy0]
    assert np.allclose(row[ix0 : ix0 + 5], logit(0.4))  # freed once, not twice
    assert math.isclose(row[ix0 + 5], logit(0.9), rel_tol=1e-6)  # the hit replaced the pass-through
    assert math.isclose(row[ix0 + 10], logit(0.9), rel_tol=1e-6)


def test_multi_resolution_levels():
    g = MultiResGrid(resolution=0.05, levels=3, size=10.0)
    assert [lv.resolution for lv in g.levels] == [0.05, 0.1, 0.2]
    assert (
        g.levels[0].shape == (200, 200) and g.levels[1].shape == (100, 100) and g.levels[2].shape == (50, 50)
    )
    g.update((0.0, 0.0), np.array([2.0]), np.array([1.0]))
    for k in range(3):
        spec = g.spec(k)
        ix, iy = spec.world_to_cell(2.0, 1.0)
        assert g.levels[k].log_odds[iy, ix] > 0  # the hit is in the same world place on every level
        assert spec.origin_x == g.origin_x


def test_grid_grows_and_keeps_content():
    g = MultiResGrid(resolution=0.05, levels=3, size=4.0)
    g.update((0.0, 0.0), np.array([1.0]), np.array([0.5]))
    before = g.occupancy(0)
    assert g.ensure(-10.0, -1.0, 12.0, 7.5, margin=1.0)
    spec, occ = g.occupancy(0)
    assert spec.origin_x <= -11.0 and spec.origin_y <= -2.0
    assert spec.origin_x + spec.width * spec.resolution >= 13.0
    assert spec.origin_y + spec.height * spec.resolution >= 8.5
    for k in range(3):  # levels stay aligned: each level covers the same rectangle
        s = g.spec(k)
        assert math.isclose(s.width * s.resolution, spec.width * spec.resolution)
    ix, iy = spec.world_to_cell(1.0, 0.5)
    bix, biy = before[0].world_to_cell(1.0, 0.5)
    assert occ[iy, ix] == before[1][biy, bix] == 90
    assert (occ >= 0).sum() == (before[1] >= 0).sum()


def test_growth_is_capped():
    g = MultiResGrid(resolution=0.05, levels=2, size=4.0, max_size=10.0)
    assert not g.ensure(-50.0, 0.0, 1.0, 1.0)
    assert g.spec(0).width * 0.05 <= 10.0 + 1e-9


def test_occupancy_export_int8():
    g = MultiResGrid(resolution=0.1, levels=1, size=4.0)
    g.update((0.0, 0.0), np.array([1.0]), np.array([0.0]))
    spec, occ = g.occupancy()
    assert occ.dtype == np.int8 and occ.shape == (spec.height, spec.width)
    assert set(np.unique(occ)) == {-1, 40, 90}


def test_occupancy_export_matches_the_log_odds():
    """The export reads the probability cache; it must give what the log-odds give: round(100 p) with
    p = 1 / (1 + exp(-l)), −1 where never observed."""
    rng = np.random.default_rng(4)
    g = MultiResGrid(resolution=0.05, levels=2, size=12.0)
    for _ in range(60):
        sensor = rng.uniform(-2.0, 2.0, 2)
        a = rng.uniform(-np.pi, np.pi, 300)
        r = rng.uniform(0.5, 5.0, 300)
        g.update((sensor[0], sensor[1]), sensor[0] + r * np.cos(a), sensor[1] + r * np.sin(a))
    for k in range(2):
        _, occ = g.occupancy(k)
        lv = g.levels[k]
        ref = np.rint(100.0 / (1.0 + np.exp(-lv.log_odds.astype(np.float64)))).astype(np.int8)
        ref[~lv.seen] = -1
        assert len(np.unique(ref)) > 10  # hits, pass-throughs and their sums: many values
        assert np.array_equal(occ, ref)
