"""Cost of the metrics service's work per message and per report, on map2_obstacles (the largest world).

python benchmarks/metrics.py   — prints a table (median of repeats, ms)
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from quadscout.common.world import load_world
from quadscout.services.metrics import MetricsAccumulator, TruthGrids, figures


def timed(fn, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(out)


def main() -> None:
    world = load_world("map2_obstacles")
    s = world.starts[0]
    rows = []
    rows.append(("TruthGrids.from_world (0.1 m)", timed(lambda: TruthGrids.from_world(world, (s.x, s.y)), 5)))
    truth = TruthGrids.from_world(world, (s.x, s.y))
    spec, occ = world.occupancy(0.05)
    grid = np.where(occ, 100, 0).astype(np.int8)
    grid[:, : grid.shape[1] // 2] = -1
    acc = MetricsAccumulator(truth)
    rows.append(
        (f"on_map, {spec.width}x{spec.height} grid at 0.05 m", timed(lambda: acc.on_map(spec, grid, 1.0), 20))
    )

    # a 1400 s mission (Table 5.3's longest) with truth at 100 Hz and a map every second
    acc = MetricsAccumulator(truth)
    n = 140_000
    t = np.linspace(0, 1400, n)
    x = s.x + 3 * np.sin(t / 60)
    y = s.y + 2 * np.sin(t / 45)
    z = np.minimum(0.05 + t, 1.0)

    def feed():
        for k in range(n):
            acc.on_truth(t[k], (x[k], y[k], z[k]), 0.0)

    rows.append((f"on_truth, per call over {n} calls [µs, not ms]", timed(feed, 1) / n * 1e3))
    for k in range(0, n, 1000):
        acc.on_estimate(t[k], (x[k], y[k]), 0.0)
    for k in range(1400):
        acc._cov_t.append(float(k))
        acc._cov.append(min(1.0, k / 1000))
    acc.on_map(spec, grid, 1400.0)
    acc.on_mission_status(1400.0, "Landed", "done")
    rows.append(("report() of that run", timed(acc.report, 3)))
    rep = acc.report()
    tw, xy = acc.mission_trajectory()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        rows.append(
            ("trajectory_png", timed(lambda: figures.trajectory_png(d / "a.png", grid, spec, xy[::10]), 3))
        )
        rows.append(
            ("heatmap_png", timed(lambda: figures.heatmap_png(d / "b.png", xy, world.bounds, 0.5, tw), 3))
        )
        c = rep["coverage"]["curve"]
        rows.append(
            (
                "coverage_png",
                timed(
                    lambda: figures.coverage_png(d / "c.png", c["time_s"], c["coverage"], c["distance_m"]), 3
                ),
            )
        )
    print(f"{'operation':<48} {'median ms':>10}")
    for name, ms in rows:
        print(f"{name:<48} {ms:>10.2f}")


if __name__ == "__main__":
    main()
