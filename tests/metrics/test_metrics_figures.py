"""The figures are written, are PNGs, are not blank, and refuse bad input."""

import numpy as np
import pytest
from matplotlib.image import imread
from metrics_synthetic import lawnmower, reveal_map, room_truth

from quadscout.services.metrics import figures

PNG = b"\x89PNG\r\n\x1a\n"


def check_png(path, min_w=300, min_h=200):
    data = path.read_bytes()
    assert data[:8] == PNG and len(data) > 5000
    img = imread(path)
    assert img.shape[1] >= min_w and img.shape[0] >= min_h
    assert img[..., :3].std() > 0.05  # not a blank canvas


@pytest.fixture(scope="module")
def scene():
    truth = room_truth()
    path = lawnmower(1500)
    spec, grid = reveal_map(truth, path[::60], 2.5)
    return truth, path, spec, grid


def test_trajectory_png(tmp_path, scene):
    truth, path, spec, grid = scene
    out = figures.trajectory_png(
        tmp_path / "sub" / "trajectory.png", grid, spec, path, [[1, 1], [9, 7]], title="t"
    )
    check_png(out)
    with pytest.raises(ValueError, match="does not match"):
        figures.trajectory_png(tmp_path / "bad.png", grid[:-1], spec, path)


def test_trajectory_png_with_an_unknown_map_and_no_path(tmp_path, scene):
    _, _, spec, grid = scene
    out = figures.trajectory_png(tmp_path / "empty.png", np.full_like(grid, -1), spec, None)
    data = out.read_bytes()
    assert data[:8] == PNG
    img = imread(out)[..., :3]
    assert img.shape[1] >= 300 and img.shape[0] >= 200
    # the map area is all "unknown": its tint is the most common colour of the picture (a free or occupied
    # drawing would make it white or black)
    colours, counts = np.unique(img.reshape(-1, 3).round(2), axis=0, return_counts=True)
    assert colours[np.argmax(counts)] == pytest.approx(np.round(figures.UNKNOWN_RGB, 2), abs=0.02)


def test_heatmap_png(tmp_path, scene):
    truth, path, *_ = scene
    t = np.linspace(0, 100, len(path))
    check_png(
        figures.heatmap_png(
            tmp_path / "heatmap.png",
            path,
            truth.bounds,
            0.5,
            stamps=t,
            obstacles=(truth.spec, truth.occupied),
        )
    )
    check_png(figures.heatmap_png(tmp_path / "heatmap2.png", path, truth.bounds, 1.0))


def test_coverage_png(tmp_path):
    t = np.linspace(0, 200, 50)
    c = 1 - np.exp(-t / 40)
    check_png(figures.coverage_png(tmp_path / "coverage.png", t, c, distance_m=t * 0.4))
    check_png(figures.coverage_png(tmp_path / "coverage1.png", t, c))


def test_repeatability_png(tmp_path, scene):
    _, path, spec, grid = scene
    runs = [
        {
            "title": f"start {k}",
            "occupancy": grid,
            "spec": spec,
            "trajectory": path[k * 100 :],
            "stops": [[1, 1]],
            "metrics": {"d": 36.3, "t": 247.0, "H": 0.229, "x": None},
        }
        for k in range(5)
    ]
    check_png(figures.repeatability_png(tmp_path / "rep.png", runs, title="map1, target"), min_w=800)
    with pytest.raises(ValueError):
        figures.repeatability_png(tmp_path / "none.png", [])
