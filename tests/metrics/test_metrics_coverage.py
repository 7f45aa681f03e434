"""Coverage, resampling and map IoU on hand-made maps with known answers."""

import numpy as np
import pytest
from metrics_synthetic import reveal_map, room_truth

from quadscout.common.grids import GridSpec
from quadscout.services.metrics import coverage as cov


def test_full_perfect_map_covers_everything_and_iou_is_one(truth):
    spec, grid = reveal_map(truth, [[5.0, 4.0]], radius=20.0)
    free, occ = cov.resample_map(spec, grid, truth.spec)
    assert cov.coverage(truth.reachable, free) == 1.0
    iou = cov.map_iou(truth.occupied, truth.reachable, free, occ, tolerance_cells=1)
    assert iou["free"] == pytest.approx(1.0)
    assert iou["occupied"] == pytest.approx(1.0)
    assert iou["occupied_strict"] == pytest.approx(1.0)


def test_half_known_map_covers_the_known_half():
    truth = room_truth()
    spec = GridSpec(0.0, 0.0, 0.05, 200, 160)
    x, _ = spec.cell_to_world(*np.meshgrid(np.arange(200), np.arange(160)))
    grid = np.where(x < 5.0, 0, -1).astype(np.int8)  # free west of x = 5, unknown east
    free, _ = cov.resample_map(spec, grid, truth.spec)
    tx, _ = truth.spec.cell_to_world(*np.meshgrid(np.arange(truth.spec.width), np.arange(truth.spec.height)))
    expected = np.count_nonzero(truth.reachable & (tx < 5.0)) / np.count_nonzero(truth.reachable)
    assert cov.coverage(truth.reachable, free) == pytest.approx(expected)
    assert 0.4 < expected < 0.6


def test_free_needs_a_majority_of_the_fine_cells():
    target = GridSpec(0.0, 0.0, 0.1, 1, 1)
    fine = GridSpec(0.0, 0.0, 0.05, 2, 2)
    two_free = np.array([[0, 0], [-1, -1]], np.int8)
    three_free = np.array([[0, 0], [0, -1]], np.int8)
    assert not cov.resample_map(fine, two_free, target)[0][0, 0]  # 2 of 4 is not more than half
    assert cov.resample_map(fine, three_free, target)[0][0, 0]
    # one occupied fine cell makes the truth cell occupied; probabilities between the thresholds are neither
    f, o = cov.resample_map(fine, np.array([[0, 0], [0, 70]], np.int8), target)
    assert f[0, 0] and o[0, 0]
    f, o = cov.resample_map(fine, np.full((2, 2), 50, np.int8), target)
    assert not f[0, 0] and not o[0, 0]


def test_coarse_map_is_looked_up_at_cell_centres():
    target = GridSpec(0.0, 0.0, 0.1, 4, 2)
    coarse = GridSpec(0.0, 0.0, 0.2, 2, 1)
    free, occ = cov.resample_map(coarse, np.array([[0, 100]], np.int8), target)
    assert free.tolist() == [[True, True, False, False]] * 2
    assert occ.tolist() == [[False, False, True, True]] * 2


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="does not match"):
        cov.resample_map(GridSpec(0, 0, 0.1, 3, 2), np.zeros((3, 2), np.int8), GridSpec(0, 0, 0.1, 3, 2))


def test_iou_tolerance_forgives_a_one_cell_shift_only():
    t = np.zeros((20, 20), bool)
    t[10, 2:18] = True
    shifted = np.roll(t, 1, axis=0)
    assert cov.iou_tolerant(t, shifted, 0) == 0.0
    assert cov.iou_tolerant(t, shifted, 1) == pytest.approx(1.0)
    assert cov.iou_tolerant(t, np.roll(t, 2, axis=0), 1) == 0.0
    spurious = t.copy()
    spurious[1, 1] = True  # one false positive far away
    assert cov.iou_tolerant(t, spurious, 1) == pytest.approx(16 / 17)
    half = t.copy()
    half[10, 10:18] = False  # half the wall missed
    assert cov.iou_tolerant(t, half, 1) == pytest.approx(9 / 16)  # the dilation reaches one more cell
    assert cov.iou_tolerant(t, half, 0) == pytest.approx(8 / 16)


def test_occupied_iou_only_asks_for_visible_surfaces():
    # a 0.5 m (5-cell) thick wall: only its face next to the free space can be seen
    occ = np.zeros((10, 20), bool)
    occ[:, 10:15] = True
    reach = np.zeros((10, 20), bool)
    reach[:, :10] = True
    vis = cov.visible_obstacles(occ, reach)
    assert vis[:, 10].all() and not vis[:, 11:].any()
    face_only = np.zeros_like(occ)
    face_only[:, 10] = True
    iou = cov.map_iou(occ, reach, reach, face_only, tolerance_cells=1)
    assert iou["occupied"] == pytest.approx(1.0)
    assert iou["free"] == pytest.approx(1.0)


def test_first_reaching_thresholds():
    c = np.array([0.1, 0.5, 0.89, 0.9, 0.96, 0.97])
    t = np.array([0.0, 10, 20, 30, 40, 50])
    assert cov.first_reaching(c, t, (0.9, 0.95, 0.99)) == {"0.9": 30.0, "0.95": 40.0, "0.99": None}
