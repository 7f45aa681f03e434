"""d, P_d, take-off, stops and clearance on hand-made trajectories with known answers."""

import math

import numpy as np
import pytest

from quadscout.common.grids import GridSpec
from quadscout.services.metrics import trajectory as trj


def square(side: float, n_per_side: int) -> np.ndarray:
    corners = np.array([[0, 0], [side, 0], [side, side], [0, side], [0, 0]], float)
    pts = [corners[0]]
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        s = np.linspace(0, 1, n_per_side + 1)[1:, None]
        pts.extend(a + s * (b - a))
    return np.array(pts)


@pytest.mark.parametrize("n", [1, 7, 500])
def test_square_path_length_is_its_perimeter_at_any_sampling(n):
    assert trj.path_length(square(2.0, n)) == pytest.approx(8.0, abs=1e-9)


def test_cumulative_distance_and_degenerate_paths():
    cum = trj.cumulative_distance(square(1.0, 2))
    assert cum[0] == 0.0 and cum[-1] == pytest.approx(4.0)
    assert np.all(np.diff(cum) >= 0)
    assert trj.path_length(np.zeros((1, 2))) == 0.0
    assert trj.path_length(np.zeros((0, 2))) == 0.0


def test_effective_distance_is_thesis_eq_4_1():
    # Table 5.1, target-based: d = 36.32 m on A = 281.25 m² gives P_d = 0.12914 (the thesis prints 0.12912)
    assert trj.effective_distance(36.32, 281.25) == pytest.approx(36.32 / 281.25)
    with pytest.raises(ValueError):
        trj.effective_distance(1.0, 0.0)


def test_takeoff_index_uses_the_resting_height_and_the_margin():
    z = np.array([0.05, 0.05, 0.1, 0.149, 0.151, 0.5, 1.0])  # rests at 0.05 m: take-off above 0.15 m
    assert trj.takeoff_index(z, 0.1) == 4
    assert trj.takeoff_index(np.full(10, 0.05), 0.1) is None


def test_detect_stops_finds_the_pauses_and_their_places():
    t = np.arange(0, 30, 0.1)
    x = np.clip(t, 0, 5) + np.clip(
        t - 15, 0, 5
    )  # move 0..5 s, stop 5..15 s at x=5, move 15..20, stop 20..30 at 10
    xy = np.column_stack([x, np.zeros_like(x)])
    stops = trj.detect_stops(t, xy, speed_max=0.1, min_duration=2.0)
    assert len(stops) == 2
    assert stops[0]["x"] == pytest.approx(5.0) and stops[0]["start"] == pytest.approx(5.0, abs=0.11)
    assert stops[0]["end"] == pytest.approx(15.0, abs=0.11)
    assert stops[1]["x"] == pytest.approx(10.0)
    # a pause shorter than min_duration is not a stop
    assert trj.detect_stops(t, xy, 0.1, 20.0) == []


def test_clearance_to_a_wall_and_to_a_pillar():
    spec = GridSpec(0.0, 0.0, 0.1, 100, 100)
    x, y = spec.cell_to_world(*np.meshgrid(np.arange(100), np.arange(100)))
    wall = x < 1.0  # wall face at x = 1.0
    tol = 0.1 / math.sqrt(2)
    assert trj.min_clearance(spec, wall, np.array([[2.0, 5.0], [3.0, 5.0]])) == pytest.approx(1.0, abs=tol)
    assert trj.min_clearance(spec, wall, np.array([[1.53, 4.2]])) == pytest.approx(0.53, abs=tol)
    pillar = (x - 5.0) ** 2 + (y - 5.0) ** 2 <= 0.5**2
    assert trj.min_clearance(spec, pillar, np.array([[5.0, 7.0], [8.0, 8.0]])) == pytest.approx(1.5, abs=tol)
    assert trj.min_clearance(spec, np.zeros((100, 100), bool), np.array([[1.0, 1.0]])) == math.inf
