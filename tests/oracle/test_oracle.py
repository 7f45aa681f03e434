"""`quadscout oracle`: the known-map reference tour, against the exact optimum of a small world by brute force,
its cache, its command line and the run annotation."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from quadscout import oracle as O

from ..worlds import room_walls, wall, world_toml, write_world

# Three rooms: A (start, 0..6 x 0..4) and B (6..12 x 0..4) open only onto C (0..12 x 4..8), through 2.5 m
# doorways in the wall y = 4. No viewpoint sees all three; a good tour looks into B from its door.
THREE_ROOMS = world_toml(
    "three_rooms",
    96.0,
    [
        *room_walls(12.0, 8.0),
        wall((0.0, 4.0), (1.5, 4.0)),
        wall((4.0, 4.0), (8.0, 4.0)),
        wall((10.5, 4.0), (12.0, 4.0)),
        wall((6.0, 0.0), (6.0, 4.0)),
    ],
    boxes=[{"center": [9.5, 6.6], "size": [1.0, 1.0], "height": 1.5}],
    anchors={0: [0.3, 0.3, 2.2], 1: [11.7, 0.3, 2.2], 2: [6.0, 7.7, 2.2]},
    starts=[{"position": [3.0, 1.5]}],
)


@pytest.fixture(scope="module")
def world_file(tmp_path_factory):
    return str(write_world(tmp_path_factory.mktemp("oracle"), THREE_ROOMS, "three_rooms.toml"))


def exact_optimum(pb: O.Problem, max_size: int) -> tuple[float, tuple[int, ...]]:
    """The shortest open path from the start over any set of up to max_size candidates that sees pb.need
    cells: every set, every order (the distances obey the triangle inequality, so a redundant stop never
    shortens a path and only covers need be enumerated in order)."""
    n = len(pb.sets)
    A = np.zeros((n, pb.n_cells), bool)
    for i, s in enumerate(pb.sets):
        A[i, s] = True
    packed = np.packbits(A, axis=1)
    base = np.packbits(pb.covered0)
    pop = np.array([bin(v).count("1") for v in range(256)], np.int64)
    best = (math.inf, ())
    D = pb.D_all
    for size in range(1, max_size + 1):
        for combo in itertools.combinations(range(n), size):
            bits = base.copy()
            for i in combo:
                bits |= packed[i]
            if int(pop[bits].sum()) < pb.need:
                continue
            for perm in itertools.permutations(combo):
                seq = (0, *[i + 1 for i in perm])
                c = sum(D[seq[k], seq[k + 1]] for k in range(len(seq) - 1))
                if c < best[0]:
                    best = (c, perm)
    return best


@pytest.mark.timeout(240)
def test_the_tour_is_within_10_percent_of_the_exact_optimum(world_file):
    # candidates on a 1 m lattice (every second cell) keep the brute force small: ~40 candidates
    pb = O.prepare(world_file, 0, params=O.OracleParams(stride=2))
    assert 20 <= len(pb.cells) <= 80, len(pb.cells)
    tour = O.plan(pb)
    assert pb.coverage(tour) >= pb.need
    got = pb.tour_cost(tour)
    assert len(tour) <= 3
    best, combo = exact_optimum(pb, max_size=len(tour) + 1)
    assert math.isfinite(best)
    print(f"oracle {got:.2f} m with {len(tour)} stops; exact {best:.2f} m with {len(combo)}")
    assert got <= 1.10 * best + 1e-9, (got, best, tour, combo)
    # the world needs a stop outside the start room: the optimum is not trivially 0
    assert best > 2.0


def test_compute_sees_95_percent_with_legs_on_the_planners_grid(world_file):
    orc = O.compute(world_file, 0)
    assert orc.coverage >= 0.95 and orc.viewpoints
    assert orc.d_oracle <= orc.d_astar + 1e-9 and orc.d_oracle > 0
    # every leg keeps the planner's safety radius on the perfect map's navigation grid
    from quadscout.common.world import load_world

    w = load_world(world_file)
    _, dist = w.distance_field(0.05, z=0.5)
    spec, _ = w.occupancy(0.05, z=0.5)
    pts = [orc.start_xy] + [p for leg in orc.legs for p in leg]
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        for t in np.linspace(0.0, 1.0, 50):
            ix, iy = spec.world_to_cell(x0 + t * (x1 - x0), y0 + t * (y1 - y0))
            assert dist[int(iy), int(ix)] > 0.3, (x0, y0, x1, y1)


def test_cache_cli_and_annotation(world_file, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert O.main(["--map", world_file, "--quiet", "--out", str(tmp_path / "tour.json")]) == 0
    first = capsys.readouterr().out
    assert "d_oracle" in first and "computed in" in first
    tour = json.loads((tmp_path / "tour.json").read_text())
    assert tour["coverage"] >= 0.95 and len(tour["legs"]) == len(tour["viewpoints"])
    assert O.main(["--map", world_file, "--quiet"]) == 0
    assert "cached" in capsys.readouterr().out
    # a run folder gets d_oracle and d95 / d_oracle
    run = tmp_path / "run"
    run.mkdir()
    (run / "report.json").write_text(json.dumps({"d95": 2 * tour["d_oracle"],
                                                 "run": {"map": world_file, "start": 0}}))
    O.annotate(run)
    rep = json.loads((run / "report.json").read_text())
    assert rep["d_oracle"] == pytest.approx(tour["d_oracle"])
    assert rep["d95_over_oracle"] == pytest.approx(2.0)
    assert (run / "oracle.json").exists()
    # a run flown at another altitude is compared with the tour planned at that altitude, not the default's
    O.annotate(run, ["vehicle.operating_altitude=1.2"])
    assert json.loads((run / "oracle.json").read_text())["cached"] is False  # planned afresh, not the cached one
    assert O.cache_key(world_file, 0, ["vehicle.operating_altitude=1.2"], None) != O.cache_key(world_file, 0, [], None)
    # bad input: a clear error, no traceback
    assert O.main(["--map", str(tmp_path / "missing.toml")]) == 2
    assert O.main(["--map", world_file, "--start", "7"]) == 2
    assert "start 7" in capsys.readouterr().err
