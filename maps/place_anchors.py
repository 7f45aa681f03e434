"""Greedy UWB anchor placement for a world: `python maps/place_anchors.py map1_obstacles [--max 12]`.

Candidates are points 0.3 m in front of every wall face, every `--step` m, at each height of `--z` (m; two
heights, `--z 2.2 0.9`, give the estimator a vertical baseline: UWB then observes z as well). Targets are the cell
centres (0.5 m) of the free space reachable from start 1, at 1 m flight height. Each anchor added is the one
that most raises sum_cells min(#anchors in line of sight and within range, --los (3)), at least --min-sep m from
the anchors already chosen (with several heights, the heights are taken in turn); the search stops when
every target has >= --los anchors in line of sight (or at --max anchors). Prints [[anchors]] TOML to paste in a map file.
Used to place the anchors of map1 and map2 (on their _obstacles variants, so the obstacles are accounted for).
"""

from __future__ import annotations

import argparse

import numpy as np

from quadscout.common.world import load_world
from quadscout.services.sensors.raycast import Raycaster


def candidates(world, step: float, inset: float, heights: list[float]) -> np.ndarray:
    pts = []
    _, dist = world.distance_field(0.1, z=1.0)
    spec, _ = world.occupancy(0.1, z=1.0)
    for w in world.walls:
        L = w.length
        ux, uy = (w.x1 - w.x0) / L, (w.y1 - w.y0) / L
        nx, ny = -uy, ux
        off = 0.5 * w.thickness + inset
        n = max(int(L // step), 1)
        for k in range(n + 1):
            s = min(k * step, L)
            for sign in (1, -1):
                pts.append((w.x0 + ux * s + sign * nx * off, w.y0 + uy * s + sign * ny * off))
    out = []
    for x, y in pts:
        ix, iy = spec.world_to_cell(x, y)
        if spec.contains(ix, iy) and dist[int(iy), int(ix)] >= inset - 0.06:
            out.extend((x, y, z) for z in heights)
    return np.unique(np.round(np.array(out), 2), axis=0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("map")
    ap.add_argument("--max", type=int, default=12)
    ap.add_argument("--step", type=float, default=1.0)
    ap.add_argument("--z", type=float, nargs="+", default=[2.2], help="anchor height(s), m")
    ap.add_argument("--range", type=float, default=30.0)
    ap.add_argument("--los", type=int, default=3, help="anchors wanted in line of sight of every target")
    ap.add_argument("--min-sep", type=float, default=3.0, help="minimum distance between anchors (m)")
    args = ap.parse_args()
    w = load_world(args.map)
    rc = Raycaster(w)
    spec, reach = w.reachable_free((w.starts[0].x, w.starts[0].y), 0.5)
    iy, ix = np.nonzero(reach)
    xs, ys = spec.cell_to_world(ix, iy)
    targets = np.stack([xs, ys, np.full_like(xs, 1.0)], axis=1)
    cand = candidates(w, args.step, 0.3, args.z)
    # keep candidates inside the building (in the reachable free space at 0.1 m)
    fspec, freach = w.reachable_free((w.starts[0].x, w.starts[0].y), 0.1)
    cix, ciy = fspec.world_to_cell(cand[:, 0], cand[:, 1])
    ok = fspec.contains(cix, ciy)
    ok[ok] = freach[ciy[ok], cix[ok]]
    cand = cand[ok]
    vis = np.zeros((len(targets), len(cand)), dtype=bool)
    for i, p in enumerate(targets):
        d = np.linalg.norm(cand - p, axis=1)
        vis[i] = (d <= args.range) & ~rc.blocked(p, cand)
    chosen: list[int] = []
    count = np.zeros(len(targets))
    want = args.los
    while len(chosen) < args.max and (count < want).any():
        gain = (np.minimum(count[:, None] + vis, want) - np.minimum(count[:, None], want)).sum(axis=0)
        gain[chosen] = -1
        if len(args.z) > 1:  # several heights: take them in turn, so the anchors in view span the heights
            height = args.z[len(chosen) % len(args.z)]
            gain[np.abs(cand[:, 2] - height) > 1e-6] = -1
        for c in chosen:  # spread the anchors: trilateration geometry is poor with clustered anchors
            # (horizontally: one candidate above another is no better than a cluster)
            gain[np.linalg.norm(cand[:, :2] - cand[c, :2], axis=1) < args.min_sep] = -1
        j = int(np.argmax(gain))
        if gain[j] <= 0:
            break
        chosen.append(j)
        count += vis[:, j]
    print(
        f"# {len(chosen)} anchors; targets with >=3 in LOS: {(count >= 3).mean():.3f}, "
        f">=2: {(count >= 2).mean():.3f}, >=1: {(count >= 1).mean():.3f}"
    )
    for k, j in enumerate(sorted(chosen, key=lambda j: (cand[j, 0], cand[j, 1]))):
        x, y, z = cand[j]
        print(f"[[anchors]]\nid = {k}\nposition = [{x:.2f}, {y:.2f}, {z:.1f}]")


if __name__ == "__main__":
    main()
