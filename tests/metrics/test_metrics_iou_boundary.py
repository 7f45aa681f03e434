"""A wall face on a cell boundary: the mapper's face cells sit on 'hidden' truth cells and must still count."""

import numpy as np

from quadscout.services.metrics.coverage import map_iou


def test_face_cells_on_hidden_truth_cells_are_hits() -> None:
    # truth: a 3-cell-thick wall in columns 4..6 (the raster marks touched cells), free space left of it
    occ = np.zeros((10, 12), bool)
    occ[:, 4:7] = True
    reachable = np.zeros_like(occ)
    reachable[:, :4] = True
    # the mapper saw the real face, one cell inside the raster's wall (column 5)
    mapped_occ = np.zeros_like(occ)
    mapped_occ[:, 5] = True
    mapped_free = reachable.copy()
    iou = map_iou(occ, reachable, mapped_free, mapped_occ, tolerance_cells=1)
    assert iou["occupied"] == 1.0
    # a wall mapped two cells out into the free space is a miss and a false positive
    wrong = np.zeros_like(occ)
    wrong[:, 2] = True
    assert map_iou(occ, reachable, mapped_free, wrong, 1)["occupied"] == 0.0
