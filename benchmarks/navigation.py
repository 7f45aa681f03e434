"""Cost of one planning update of the map-based navigators on a map2-sized grid (45 m x 25 m at 0.05 m).

A synthetic office floor (rooms off a corridor, 2.5 m doors, a few obstacles) is revealed by a perfect 8 m
range sensor along the corridor, so the map is part known, part unknown, like mid-mission. Then each step is
timed, median of N repetitions:

    python benchmarks/navigation.py [--reps 20]

With --compare it also runs the closed-loop test's floor plans (tests/navigation/...closed_loop.py: perfect
8 m sensor, point vehicle) for both planners from several starts and prints path length, goals and coverage.

With --missions it flies whole missions in the in-process mini stack (tests/navigation/ministack.py: the real
navigation, flight and mission services, a ray-cast LIDAR, the mapper's grid on the true pose) and times every
step of navigation's loop (each map, flight status and timer tick it handles) in CPU time of its thread, which
moves less with the machine's load than wall time: the planner step must never block the loop > 50 ms.

    python benchmarks/navigation.py --missions [--maps map2 map2_obstacles office warehouse] [--algorithms ...]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np

from quadscout.common.grids import GridSpec
from quadscout.services.navigation import make_navigator
from quadscout.services.navigation.navgrid import build_navgrid
from quadscout.services.navigation.params import FrontierParams, TargetParams
from quadscout.services.navigation.target import Point, find_open_spaces, information_gain

RES = 0.05
W, H = 45.0, 25.0


def office() -> tuple[GridSpec, np.ndarray]:
    spec = GridSpec(-0.5, -0.5, RES, int((W + 1) / RES), int((H + 1) / RES))
    walls = np.zeros(spec.shape, dtype=bool)

    def box(x0, y0, x1, y1, value=True):
        ix0, iy0 = spec.world_to_cell(x0, y0)
        ix1, iy1 = spec.world_to_cell(x1, y1)
        walls[int(iy0) : int(iy1) + 1, int(ix0) : int(ix1) + 1] = value

    for y in (0.0, H):
        box(0.0, y - 0.05, W, y + 0.05)
    for x in (0.0, W):
        box(x - 0.05, 0.0, x + 0.05, H)
    for y in (10.0, 14.0):  # corridor walls, a door into every room
        box(0.0, y - 0.05, W, y + 0.05)
        for x in np.arange(2.0, W - 3.0, 7.5):
            box(x, y - 0.1, x + 2.5, y + 0.1, False)
    for x in np.arange(7.5, W, 7.5):  # room walls
        box(x - 0.05, 0.0, x + 0.05, 10.0)
        box(x - 0.05, 14.0, x + 0.05, H)
    for x, y in ((4.0, 5.0), (19.0, 20.0), (33.0, 4.0)):
        box(x, y, x + 1.0, y + 1.0)
    return spec, walls


def reveal(
    spec: GridSpec, walls: np.ndarray, poses: list[tuple[float, float]], max_range: float = 8.0
) -> np.ndarray:
    occ = np.full(spec.shape, -1, dtype=np.int8)
    ang = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    t = np.arange(0.0, max_range, RES / 2)
    for x, y in poses:
        ix, iy = spec.world_to_cell(x + np.cos(ang)[:, None] * t, y + np.sin(ang)[:, None] * t)
        inside = spec.contains(ix, iy)
        ix, iy = np.clip(ix, 0, spec.width - 1), np.clip(iy, 0, spec.height - 1)
        hit = walls[iy, ix] | ~inside
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), t.size)
        before = np.arange(t.size)[None, :] < first[:, None]
        occ[iy[before], ix[before]] = np.where(occ[iy[before], ix[before]] == 100, 100, 0)
        rows = np.nonzero(first < t.size)[0]
        hx, hy = ix[rows, first[rows]], iy[rows, first[rows]]
        ok = walls[hy, hx]
        occ[hy[ok], hx[ok]] = 100
    return occ


def median_ms(fn, reps: int) -> float:
    """Median CPU time (ms, this thread) of fn(): less sensitive to the machine's load than wall time."""
    fn()  # the first call may load numba's cached kernels
    times = []
    for _ in range(reps):
        t0 = time.thread_time()
        fn()
        times.append((time.thread_time() - t0) * 1e3)
    return statistics.median(times)


def missions(maps: list[str], algorithms: list[str]) -> None:
    """Whole missions in the mini stack: the CPU time of every step of navigation's loop."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tests/navigation/ministack.py"
    spec = importlib.util.spec_from_file_location("ministack", path)
    ms = importlib.util.module_from_spec(spec)
    sys.modules["ministack"] = ms  # dataclasses look their module up while the class is built
    spec.loader.exec_module(ms)
    print(f"| {'map':<15} | {'planner':<8} | {'steps':>6} | {'median ms':>9} | {'p99 ms':>7} | {'max ms':>7} | "
          f"{'steps > 50 ms':>13} | {'d_explore m':>11} | {'d m':>6} | {'t s':>6} | {'coverage':>8} | done |")
    print("|" + "|".join("-" * (n + 2) for n in (15, 8, 6, 9, 7, 7, 13, 11, 6, 6, 8, 4)) + "|")
    for m in maps:
        for alg in algorithms:
            r = ms.fly(m, alg, 0)
            cpu = np.asarray(r.planner_ms[1:])  # the first handles the start-up (the look-around's first tick)
            busy = cpu[cpu > 0.05]
            cov = r.report["coverage"]["final"]
            d = r.report["d_explore"]
            print(f"| {m:<15} | {alg:<8} | {busy.size:6d} | {np.median(busy):9.2f} | {np.percentile(busy, 99):7.2f} | "
                  f"{busy.max():7.1f} | {int((busy > 50).sum()):13d} | {d if d is None else round(d, 1)!s:>11} | "
                  f"{r.report['d']:6.1f} | {r.report['t']:6.1f} | {100 * cov:7.1f}% | {'yes' if r.success else 'no':>4} |",
                  flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--compare", action="store_true", help="closed-loop comparison of target and frontier")
    ap.add_argument("--missions", action="store_true", help="time navigation's loop over whole missions")
    ap.add_argument("--maps", nargs="+", default=["map2", "map2_obstacles", "office", "warehouse"])
    ap.add_argument("--algorithms", nargs="+", default=["target", "frontier", "tour"])
    args = ap.parse_args()
    if args.missions:
        missions(args.maps, args.algorithms)
        return
    if args.compare:
        compare()
    spec, walls = office()
    occ = reveal(spec, walls, [(x, 12.0) for x in np.arange(2.0, 44.0, 2.0)] + [(5.0, 5.0), (12.0, 18.0)])
    p = TargetParams()
    nav = build_navgrid(spec, occ)
    pose = (3.0, 12.0, 0.0)
    rows = []
    rows.append(("build_navgrid (920x520 -> 92x52)", median_ms(lambda: build_navgrid(spec, occ), args.reps)))
    rows.append(
        ("information_gain (4 m disk)", median_ms(lambda: information_gain(nav, 4.0, 0.9), args.reps))
    )
    rows.append(("find_open_spaces", median_ms(lambda: find_open_spaces(nav, p, [pose[:2]], []), args.reps)))

    def first_update(alg, params):
        def run():
            make_navigator(alg, params).update(spec, occ, pose, None, 0.0)

        return run

    rows.append(
        ("target: first update (map + plan)", median_ms(first_update("target", TargetParams()), args.reps))
    )

    def astar_update():
        # the only point is in the far room on the other side: the straight line is blocked, A* decides
        n = make_navigator("target", TargetParams(min_discover_distance=100.0))
        n.s.to_visit = [Point((40.25, 5.25))]
        d = n.update(spec, occ, pose, None, 0.0)
        assert d.action == "goal" and d.goal.mode == "astar", d

    rows.append(("target: update choosing by A* (35 m path)", median_ms(astar_update, args.reps)))
    n = make_navigator("target", TargetParams())
    n.update(spec, occ, pose, None, 0.0)
    rows.append(
        (
            "target: update in flight (new map, shortcut check)",
            median_ms(lambda: n.update(spec, occ, pose, None, 1.0), args.reps),
        )
    )
    rows.append(
        (
            "frontier: first update (map + Dijkstra + smoothing)",
            median_ms(first_update("frontier", FrontierParams()), args.reps),
        )
    )
    f = make_navigator("frontier", FrontierParams())
    f.update(spec, occ, pose, None, 0.0)
    rows.append(
        (
            "frontier: update in flight (replan checks)",
            median_ms(lambda: f.update(spec, occ, (4.0, 12.0, 0.0), None, 1.0), args.reps),
        )
    )
    from quadscout.services.navigation.params import TourParams

    rows.append(("tour: first update (clusters, views, TSP, refinement)",
                 median_ms(first_update("tour", TourParams()), args.reps)))
    tn = make_navigator("tour", TourParams())
    tn.update(spec, occ, pose, None, 0.0)
    rows.append(("tour: update in flight (viewpoint and path checks)",
                 median_ms(lambda: tn.update(spec, occ, (4.0, 12.0, 0.0), None, 1.0), args.reps)))
    print(
        f"map {W:.0f} m x {H:.0f} m at {RES} m = {spec.width} x {spec.height} cells; "
        f"nav grid {nav.spec.width} x {nav.spec.height} at {nav.spec.resolution} m; "
        f"{int((occ >= 0).sum())} known cells; median of {args.reps}"
    )
    print(f"| {'step':<52} | {'ms':>8} |")
    print(f"|{'-' * 54}|{'-' * 10}|")
    for name, ms in rows:
        print(f"| {name:<52} | {ms:8.2f} |")


def compare() -> None:
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tests/navigation/test_navigation_target_closed_loop.py"
    spec = importlib.util.spec_from_file_location("closed_loop", path)
    cl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cl)
    starts = {
        "rooms": [(1.5, 7.0), (12.0, 3.0), (22.5, 1.0)],
        "offices": [(28.0, 6.5), (2.0, 2.0), (15.0, 14.0)],
    }
    print(
        f"| {'plan':<8} | {'start':<12} | {'planner':<8} | {'path m':>7} | {'goals':>5} | {'coverage':>8} | "
        f"{'min wall m':>10} | {'done':<4} |"
    )
    print("|" + "|".join("-" * (n + 2) for n in (8, 12, 8, 7, 5, 8, 10, 4)) + "|")
    for kind, poses in starts.items():
        for start in poses:
            for alg, params in (("target", TargetParams()), ("frontier", FrontierParams())):
                r = cl.run(kind, alg, params, start)
                print(
                    f"| {kind:<8} | {str(start):<12} | {alg:<8} | {r['travelled']:7.1f} | "
                    f"{r['status'].goals:5d} | {100 * r['coverage']:7.2f}% | {r['min_clearance']:10.2f} | "
                    f"{str(r['done']):<4} |"
                )
    print()


if __name__ == "__main__":
    main()
