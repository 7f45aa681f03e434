"""quadscout.common.grids.count_classes: the per-cell class counts behind metrics' coverage and navigation's grid."""

from __future__ import annotations

import numpy as np

from quadscout.common.grids import count_classes, occupancy_to_classes


def test_counts_by_hand():
    # a 2 x 4 map onto a 1 x 2 target: columns 0-1 → target column 0, columns 2-3 → 1
    occ = np.array([[-1, 0, 65, 64],
                    [25, 26, 100, -1]], np.int8)
    total, free, occupied = count_classes(occ, np.array([0, 0, 1, 1]), np.array([0, 0]), 2, 1, 65, 25)
    assert total.tolist() == [4, 4]
    assert free.tolist() == [2, 0]  # 0 and 25 are free; 26 and 64 are neither; −1 unknown
    assert occupied.tolist() == [0, 2]  # 65 and 100


def test_cells_outside_the_target_are_not_counted():
    occ = np.zeros((3, 3), np.int8)
    total, free, _ = count_classes(occ, np.array([-1, 0, 5]), np.array([0, 7, 0]), 2, 1, 65, 25)
    assert total.tolist() == [2, 0] and free.tolist() == [2, 0]  # rows 0 and 2, column 1 only


def test_agrees_with_the_class_masks():
    rng = np.random.default_rng(1)
    occ = rng.integers(-1, 101, (40, 60)).astype(np.int8)
    k = 4
    total, free, occupied = count_classes(occ, np.arange(60) // k, np.arange(40) // k, 15, 10, 65, 25)
    f, o, _ = occupancy_to_classes(occ, 65, 25)
    assert np.array_equal(free.reshape(10, 15), f.reshape(10, k, 15, k).sum(axis=(1, 3)))
    assert np.array_equal(occupied.reshape(10, 15), o.reshape(10, k, 15, k).sum(axis=(1, 3)))
    assert (total == k * k).all()
