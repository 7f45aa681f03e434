"""Ground truth: occupancy, reachable free space, closure, anchors in range, doorways passable."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from quadscout.common.world import WorldError, load_world
from quadscout.services.sensors.raycast import Raycaster

from ..worlds import world_toml, write_world

MAPS = ("map1", "map1_obstacles", "map2", "map2_obstacles")
FOUR = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]])


def inside_mask(w, spec):
    """Cells strictly inside the outer walls' bounding box (minus the wall band)."""
    xs, ys = spec.cell_to_world(np.arange(spec.width), np.arange(spec.height))
    X, Y = np.meshgrid(xs, ys)
    xmin, ymin, xmax, ymax = w.bounds
    return (xmin + 0.2 < X) & (xmax - 0.2 > X) & (ymin + 0.2 < Y) & (ymax - 0.2 > Y)


def test_occupancy_box_room_exact(tmp_path):
    text = world_toml(
        "r",
        1,
        boxes=[
            {"center": [1.0, 1.0], "size": [1.0, 0.5], "height": 1.0},
            {"center": [3.0, 1.0], "size": [0.5, 0.5], "height": 0.3},
        ],
        starts=[{"position": [2.2, 1.0]}],
    )
    w = load_world(str(write_world(tmp_path, text, "r.toml")), min_anchors=0)
    spec, occ = w.occupancy(0.25, z=0.5)
    assert spec.origin_x == pytest.approx(0.25) and spec.resolution == 0.25
    # box 1 spans x 0.5..1.5, y 0.75..1.25 → cells touching it (closed squares)
    ix, iy = spec.world_to_cell(1.0, 1.0)
    assert occ[iy, ix]
    # closed squares: the cells that share an edge with the box touch it too → 6 x 4 cells
    assert occ.sum() == 24
    X, Y = spec.cell_to_world(*np.meshgrid(np.arange(spec.width), np.arange(spec.height)))
    assert (np.abs(X[occ] - 1.0) <= 0.625 + 1e-9).all() and (np.abs(Y[occ] - 1.0) <= 0.375 + 1e-9).all()
    # the low box (top at 0.3 m) is not at z = 0.5 but is at z = 0.2
    ix, iy = spec.world_to_cell(3.0, 1.0)
    assert not occ[iy, ix]
    _, occ_low = w.occupancy(0.25, z=0.2)
    assert occ_low[iy, ix]


@pytest.mark.parametrize("res", [0.05, 0.1, 0.37, 0.5, 1.0])
def test_thin_wall_never_leaks(tmp_path, res):
    """A 0.1 m wall at a slant stays a closed barrier at any resolution (conservative raster)."""
    p = tmp_path / "w.toml"
    walls = [(0, 0, 6, 0), (6, 0, 6, 6), (6, 6, 0, 6), (0, 6, 0, 0), (0.0, 0.0, 6, 6)]
    text = (
        'name="w"\nfloor_area=36\n'
        + "".join(f"[[walls]]\nfrom=[{a},{b}]\nto=[{c},{d}]\nthickness=0.1\n" for a, b, c, d in walls)
        + "[[starts]]\nposition=[4.5,1.0]\n"
    )
    p.write_text(text)
    w = load_world(str(p), min_anchors=0)
    spec, reach = w.reachable_free((4.5, 1.0), res)
    X, Y = spec.cell_to_world(*np.meshgrid(np.arange(spec.width), np.arange(spec.height)))
    assert not (reach & (Y > X + 0.1)).any()  # nothing across the diagonal
    assert reach.sum() > 0


@pytest.mark.parametrize("name", MAPS)
def test_maps_closed_and_all_free_space_reachable(name):
    w = load_world(name)
    for res in (0.1, 0.5):
        spec, free = w.free_space(res)
        inside = inside_mask(w, spec)
        reach0 = None
        for s in w.starts:
            spec, reach = w.reachable_free((s.x, s.y), res)
            # closed: nothing outside the outer walls is reachable
            xs, ys = spec.cell_to_world(np.arange(spec.width), np.arange(spec.height))
            X, Y = np.meshgrid(xs, ys)
            xmin, ymin, xmax, ymax = w.bounds
            assert not (reach & ((xmin > X) | (xmax < X) | (ymin > Y) | (ymax < Y))).any()
            if reach0 is None:
                reach0 = reach
            assert (reach == reach0).all(), "every start reaches the same free space"
        # every free area inside is reachable: what is free but not reached is only slivers of cells
        # trapped between an obstacle and a wall, no area of its own (< 0.5 m²)
        lost = free & inside & ~reach0
        labels, n = ndimage.label(lost, structure=FOUR)
        if n:
            sizes = ndimage.sum(lost, labels, range(1, n + 1)) * res * res
            assert sizes.max() < 0.5, f"{name}: an unreachable free area of {sizes.max():.2f} m² at {res} m"
        # reachable free area is the floor area minus walls and obstacles
        # (the conservative raster loses about a cell's width along every wall)
        assert (0.85 if res <= 0.1 else 0.7) * w.floor_area < reach0.sum() * res * res < w.floor_area


@pytest.mark.parametrize("name", MAPS)
def test_doorways_pass_the_target_planner(name):
    """The thesis planners use 0.5 m cells with a clearance of 2 cells (1 m): with that inflation the free
    space must stay one connected piece (every room reachable), apart from pockets behind obstacles."""
    w = load_world(name)
    spec, free = w.free_space(0.5, clearance=1.0)
    labels, n = ndimage.label(free, structure=FOUR)
    sizes = np.bincount(labels.ravel())[1:]
    biggest = sizes.max()
    assert biggest >= 0.93 * sizes.sum(), f"{name}: the planner's free space splits: {sorted(sizes)[-5:]}"
    for s in w.starts:
        ix, iy = spec.world_to_cell(s.x, s.y)
        assert labels[iy, ix] == 1 + int(np.argmax(sizes)), "every start is in the main free space"
    if not name.endswith("obstacles"):
        assert n == 1


@pytest.mark.parametrize("name", MAPS)
def test_three_anchors_in_range_everywhere(name):
    w = load_world(name)
    A = w.anchor_positions()
    assert len(A) >= 3
    spec, reach = w.reachable_free((w.starts[0].x, w.starts[0].y), 0.25)
    iy, ix = np.nonzero(reach)
    xs, ys = spec.cell_to_world(ix, iy)
    P = np.stack([xs, ys, np.full_like(xs, 1.0)], axis=1)
    d = np.linalg.norm(P[:, None, :] - A[None, :, :], axis=2)
    assert ((d <= 30.0).sum(axis=1) >= 3).all()
    # and mostly in line of sight: >= 3 anchors in LOS on >= 85 % of the free space, >= 1 on 99 %
    rc = Raycaster(w)
    sub = P[:: max(len(P) // 1500, 1)]
    nlos = np.array([((np.linalg.norm(A - p, axis=1) <= 30) & ~rc.blocked(p, A)).sum() for p in sub])
    assert (nlos >= 3).mean() >= 0.85
    assert (nlos >= 1).mean() >= 0.99
    # anchors are inside the building, in free space
    spec, free = w.free_space(0.1)
    aix, aiy = spec.world_to_cell(A[:, 0], A[:, 1])
    assert free[aiy, aix].all()


def test_reachable_free_rejects_bad_start():
    w = load_world("map1")
    with pytest.raises(WorldError, match="not in free space"):
        w.reachable_free((7.5, 4.0), 0.1)  # inside partition 1
    with pytest.raises(WorldError):
        w.reachable_free((100.0, 4.0), 0.1)


def test_clearance_shrinks_free_space():
    w = load_world("map1")
    s = w.starts[0]
    _, r0 = w.reachable_free((s.x, s.y), 0.1)
    _, r1 = w.reachable_free((s.x, s.y), 0.1, clearance=0.5)
    assert r1.sum() < r0.sum() and not (r1 & ~r0).any()
    spec, d = w.distance_field(0.1)
    assert (d[r1] >= 0.5).all()
