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


# --- labels (issue 22 item 9) ----------------------------------------------------------------------------

def _boxes(ax, gid):
    from matplotlib.text import Text

    r = ax.figure.canvas.get_renderer()
    out = []
    for t in ax.texts:
        if t.get_gid() == gid:
            t.update_positions(r)
            out.append((t.get_text(), Text.get_window_extent(t, r)))
    return out


def test_the_trajectory_title_names_map_algorithm_and_start(scene):
    _, path, spec, grid = scene
    title = figures.run_title("map1", "target", 0, 2, seed=3)
    assert title == "map1, target, start 0, seed 3: 2 stops"
    fig = figures.trajectory_figure(grid, spec, path, [[1, 1], [9, 7]], title=title)
    assert fig.axes[0].get_title() == title


def test_stop_labels_do_not_overlap_each_other_or_other_stops(scene):
    _, path, spec, grid = scene
    # three stops within 15 cm (the markers overlap), a pair 40 cm apart, one alone
    stops = np.array([[2.0, 2.0], [2.1, 2.05], [2.05, 2.15], [6.0, 4.0], [6.4, 4.0], [8.0, 6.0]])
    fig = figures.trajectory_figure(grid, spec, path, stops)
    ax = fig.axes[0]
    labels = _boxes(ax, figures.STOP_LABEL_GID)
    assert sorted(t for t, _ in labels) == [str(k) for k in range(1, 7)]
    for i, (ti, a) in enumerate(labels):
        for tj, b in labels[i + 1:]:
            assert not a.overlaps(b), f"stop labels {ti} and {tj} overlap"
    r_px = 0.5 * figures.STOP_MS * fig.dpi / 72.0
    pts = ax.transData.transform(stops)
    for text, box in labels:
        for k, (x, y) in enumerate(pts):
            if str(k + 1) != text:  # a number covers no other stop's marker
                assert not (box.x0 < x + r_px and x - r_px < box.x1 and box.y0 < y + r_px and y - r_px < box.y1), \
                    f"label {text} covers stop {k + 1}"
    # a stop with room keeps its number on it
    alone = dict(labels)["6"]
    assert alone.contains(*pts[5])


def test_the_start_marker_shows_when_the_run_ends_where_it_began(scene, tmp_path):
    _, path, spec, grid = scene
    loop = np.vstack([path[:400], path[:1]])  # back home: start and end at the same point
    out = figures.trajectory_png(tmp_path / "home.png", grid, spec, loop, None, dpi=100)
    fig = figures.trajectory_figure(grid, spec, loop, None)
    fig.savefig(tmp_path / "same.png", dpi=fig.dpi)  # the same layout, pixel for pixel, without "tight"
    img = imread(tmp_path / "same.png")[..., :3]
    x, y = fig.axes[0].transData.transform(loop[0])
    row, col = int(round(img.shape[0] - y)), int(round(x))
    patch = img[row - 12:row + 13, col - 12:col + 13].reshape(-1, 3)
    green = np.array([int(figures.START_COLOR[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    red = np.array([int(figures.END_COLOR[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    # the start's outline is visible (≈160 px here; drawn under the end's square, as before, it showed 4 px) …
    assert (np.abs(patch - green).max(axis=1) < 0.1).sum() > 60
    assert (np.abs(patch - red).max(axis=1) < 0.1).sum() > 10  # … around the end's square
    check_png(out)


def test_the_heatmap_scale_leaves_out_the_start_bin_and_says_so(scene):
    truth, path, *_ = scene
    t = np.linspace(0, 100, len(path))
    hover = np.repeat(path[:1], 2000, axis=0)  # 2000 samples at the start: take-off and turning on the spot
    xy = np.vstack([hover, path])
    stamps = np.concatenate([np.linspace(-40, 0, 2000, endpoint=False), t])
    fig = figures.heatmap_figure(xy, truth.bounds, 0.5, stamps=stamps)
    ax, _, ax3 = fig.axes[:3]
    assert "colour scale without the start's bin" in ax.get_title()
    mesh = ax.collections[0]
    assert mesh.norm.vmax < 10.0  # the next largest bin, not the ~40 s of the start's
    assert ax3.get_zlabel() == "time in bin [s]"
    plain = figures.heatmap_figure(path, truth.bounds, 1.0)  # no stamps: counts, and a full label too
    assert plain.axes[-1].get_zlabel() == "samples in bin [samples]"
    assert "start's bin" not in plain.axes[0].get_title()
