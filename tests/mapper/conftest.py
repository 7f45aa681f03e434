"""Shared fixtures of the mapper tests: a synthetic room and its ray caster."""

from __future__ import annotations

import numpy as np
import pytest

from ..lidar2d import segment_ranges

# a 8.3 m x 6.2 m room whose walls do not lie on cell boundaries, with a box, a slanted wall and a pillar
ROOM_SEGMENTS = [
    ((0.013, 0.021), (8.313, 0.021)),
    ((8.313, 0.021), (8.313, 6.221)),
    ((8.313, 6.221), (0.013, 6.221)),
    ((0.013, 6.221), (0.013, 0.021)),
    ((3.07, 2.03), (4.11, 2.03)),
    ((4.11, 2.03), (4.11, 3.04)),
    ((4.11, 3.04), (3.07, 3.04)),
    ((3.07, 3.04), (3.07, 2.03)),
    ((6.0, 4.0), (7.2, 5.1)),
    ((1.5, 4.5), (1.9, 4.5)),
    ((1.9, 4.5), (1.9, 4.9)),
    ((1.9, 4.9), (1.5, 4.9)),
    ((1.5, 4.9), (1.5, 4.5)),
]


def raycast(pose, angles, segments=ROOM_SEGMENTS, range_max: float = 30.0) -> np.ndarray:
    """Ranges (m, +inf for no return) of beams at `angles` (rad, sensor frame) from `pose` (x, y, yaw)."""
    return segment_ranges(pose, angles, segments, range_max)


@pytest.fixture
def hokuyo_angles() -> np.ndarray:
    """1081 beams over 270 deg (Hokuyo UTM-30LX)."""
    return np.radians(np.linspace(-135.0, 135.0, 1081))


@pytest.fixture
def room():
    return raycast


@pytest.fixture
def room_segments():
    return ROOM_SEGMENTS
