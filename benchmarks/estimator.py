"""Estimator benchmark: cost of each filter step, and accuracy of both UWB modes on synthetic flights and on
the real stack.

    python benchmarks/estimator.py [--seeds 4 5 6] [--duration 60]        # timings + synthetic flights
    python benchmarks/estimator.py --stack [--stack-seeds 0 1]            # + the real sim/sensors/estimator
    python benchmarks/estimator.py --desk-row [--seeds 1 2 3 4 5]         # only the altitude over desks

`--stack` flies tests/estimator/estimator_flight.py's scripted path through map2_obstacles with the real sim,
sensors and estimator processes (lockstep, rtf max), both UWB modes, with and without the sensors' NLOS model
(without: nlos_bias = 0 and sigma_nlos = sigma_los, the blocked ranges are as good as the clear ones), and
with the synthetic slam/pose (truth + 3 cm / 0.5 deg at 40 Hz). It takes ~1.5 min of wall time per flight.

`--desk-row` flies tests/estimator/height_flight.py's row of five 0.75 m desks (the sensors' sonar model, IMU,
UWB) at three heights and five speeds and prints the largest |z error| of each flight: slow passes are where
the sonar's cone slides over a desk's side in one-inch pieces (docs/estimator.md, "Sonar").

Timings are medians of many calls (the machine is shared; medians are what is stable). The accuracy table
runs the synthetic flights of tests/estimator/estimator_synthetic.py (60 s, 6 anchors, sigma_uwb = 0.1 m)
with seeds other than the ones the tests use.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "estimator"))

from estimator_flight import horizontal_rmse, nees, run_flight, yaw_rmse  # noqa: E402
from estimator_synthetic import ANCHOR_IDS, ANCHORS, ScenarioConfig, make_scenario, run  # noqa: E402
from height_flight import DESKS, along_the_row, fly, furniture_world, make_flight  # noqa: E402

from quadscout.services.estimator.ekf import Estimator  # noqa: E402
from quadscout.services.estimator.params import EstimatorParams  # noqa: E402
from quadscout.services.estimator.trilateration import trilaterate  # noqa: E402


def _median_us(fn, n: int) -> float:
    ts = np.empty(n)
    for i in range(n):
        a = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - a
    return float(np.median(ts) * 1e6)


def _warm(mode: str) -> Estimator:
    est = Estimator(EstimatorParams(uwb_mode=mode))
    run(est, make_scenario(ScenarioConfig(seed=9, duration=3.0, slam=False)))
    return est


def timings(n: int = 3000) -> list[tuple[str, float]]:
    return _mode_timings("ranges", n) + _mode_timings("trilateration", n)


def _mode_timings(mode: str, n: int) -> list[tuple[str, float]]:
    rows = []
    est = _warm(mode)
    s = est.state()
    t = [s.stamp]
    f, w = np.array([0.1, -0.05, 9.81]), np.array([0.01, -0.02, 0.05])

    def imu(est=est, t=t, f=f, w=w):
        t[0] += 0.005
        est.on_imu(t[0], f, w, 0.01, -0.02, 0.0)

    rows.append((f"{mode}: IMU predict (on_imu)", _median_us(imu, n)))
    est = _warm(mode)  # the updates are timed on a fresh, flying filter (the IMU loop above drifted it)
    t = [est.state().stamp]
    r = np.linalg.norm(ANCHORS - est.state().position, axis=1)
    if mode == "ranges":
        rows.append(("ranges: one range update (on_uwb, 1 range)",
                     _median_us(lambda est=est, r=r: est.on_uwb(t[0], ANCHOR_IDS[:1], r[:1]), n)))
        rows.append(("ranges: UWB epoch, 6 ranges (on_uwb)",
                     _median_us(lambda est=est, r=r: est.on_uwb(t[0], ANCHOR_IDS, r), n)))
        rows.append(("ranges: last_fix() (debug fix, solved on demand)",
                     _median_us(lambda est=est, r=r: (est.on_uwb(t[0], ANCHOR_IDS, r), est.last_fix()), n)
                     - rows[-1][1]))
        z = est.state().position[2]
        rows.append(("trilaterate(), 6 ranges, 2D (z given)",
                     _median_us(lambda r=r, z=z: trilaterate(ANCHORS, r, 0.1, z_fixed=z), n)))
        rows.append(("trilaterate(), 6 ranges, 3D",
                     _median_us(lambda r=r: trilaterate(ANCHORS, r, 0.1, z_fixed=None), n)))
        h = (z - est.ground_offset) / (math.cos(0.01) * math.cos(0.02))
        assert est.on_sonar(t[0], h), "the sonar benchmark must time an accepted update"
        rows.append(("sonar update (on_sonar)",
                     _median_us(lambda est=est, h=h: est.on_sonar(t[0], h), n)))
        s = est.state()
        cov = np.diag([1e-3, 1e-3, 1e-4])
        rows.append(("slam/pose update (on_slam_pose)",
                     _median_us(lambda est=est, s=s: est.on_slam_pose(t[0], s.position[0], s.position[1],
                                                                     s.yaw, cov), n)))
        rows.append(("state()", _median_us(est.state, n)))
    else:
        rows.append(("trilateration: UWB epoch, 6 ranges (fix + update)",
                     _median_us(lambda est=est, r=r: est.on_uwb(t[0], ANCHOR_IDS, r), n)))
    return rows


def accuracy(seeds, duration):
    rows = []
    for nlos in (False, True):
        for slam in (False, True):
            for mode in ("ranges", "trilateration"):
                h, y, zr, n7, wall, gated = [], [], [], [], [], []
                for seed in seeds:
                    sc = make_scenario(ScenarioConfig(seed=seed, nlos=nlos, slam=slam, duration=duration))
                    est = Estimator(EstimatorParams(uwb_mode=mode))
                    a = time.perf_counter()
                    res = run(est, sc)
                    wall.append(time.perf_counter() - a)
                    h.append(res.horizontal_rmse(t0=1.0))
                    y.append(math.degrees(res.yaw_rmse(t0=1.0)))
                    zr.append(float(np.sqrt(np.mean((res.pos[:, 2] - res.true_pos[:, 2]) ** 2))))
                    n7.extend(res.nees()[1000::1000])
                    c = est.counters
                    gated.append(c["uwb_range_gated"] + c["uwb_fix_gated"] + c["uwb_fix_failed"])
                rows.append((mode, nlos, slam, np.mean(h), np.max(h), np.mean(y), np.mean(zr), np.mean(n7),
                             np.mean(gated), np.mean(wall)))
    return rows


def stack_accuracy(seeds: list[int]):
    """Rows of the real-stack table: one flight per (mode, NLOS, slam/pose, seed)."""
    rows = []
    for slam in (False, True):
        for nlos in (False, True):
            for mode in ("ranges", "trilateration"):
                h, y, zr, n7, rej, wall, done = [], [], [], [], [], [], []
                for seed in seeds:
                    lg = run_flight(mode, nlos=nlos, slam=slam, seed=seed, wall_timeout=400.0, sim_limit=120.0)
                    ti, pi = lg.matched(1.0)
                    h.append(horizontal_rmse(lg))
                    y.append(math.degrees(yaw_rmse(lg)))
                    zr.append(float(np.sqrt(np.mean((lg.pose_p[pi, 2] - lg.truth_p[ti, 2]) ** 2))))
                    n7.extend(nees(lg, every=4.0))
                    c = lg.heartbeat
                    rej.append(c.get("uwb_range_nlos", 0) + c.get("uwb_range_gated", 0) + c.get("uwb_fix_gated", 0)
                               + c.get("uwb_fix_failed", 0))
                    wall.append(lg.wall_s)
                    done.append(lg.finished)
                rows.append((mode, nlos, slam, np.mean(h), np.max(h), np.mean(y), np.mean(zr), np.mean(n7),
                             len(n7), np.mean(rej), np.mean(wall), all(done)))
                r = rows[-1]
                print(f"  ({mode}, nlos={nlos}, slam={slam}: {r[3]:.3f} m, {r[10]:.0f} s wall)", file=sys.stderr)
    return rows


DESK_ROW_HEIGHTS = (1.2, 1.0, 0.9)  # m: the body origin; 0.9 m puts the sonar ~0.15 m over the desks
DESK_ROW_SPEEDS = (1.0, 0.3, 0.15, 0.08, 0.04)  # m/s


def desk_row(seeds: list[int]) -> None:
    """Largest |z error| (m) of each flight along the desk row, per height and speed, one column per seed."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        world = furniture_world(Path(tmp), DESKS)
        print(f"desk row (0.75 m desks), max |z error| (m), seeds {seeds}")
        print("| height (m) | " + " | ".join(f"{v} m/s" for v in DESK_ROW_SPEEDS) + " |")
        print("|---|" + "---:|" * len(DESK_ROW_SPEEDS))
        for z in DESK_ROW_HEIGHTS:
            cells = []
            for speed in DESK_ROW_SPEEDS:
                path, duration = along_the_row(speed, z)
                errs = [float(np.max(np.abs(fly(Estimator(EstimatorParams()),
                                                make_flight(world, path, duration, seed=s)).z_error())))
                        for s in seeds]
                cells.append(" / ".join(f"{e:.3f}" for e in errs))
            print(f"| {z} | " + " | ".join(cells) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[4, 5, 6])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--stack", action="store_true", help="also fly the real sim + sensors + estimator")
    ap.add_argument("--stack-only", action="store_true", help="only the real-stack table")
    ap.add_argument("--stack-seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--desk-row", action="store_true", help="only the altitude over a row of desks")
    a = ap.parse_args()
    if a.desk_row:
        desk_row(a.seeds)
        return
    if a.stack_only:
        _print_stack(a.stack_seeds)
        return
    print("| step | median (us) |\n|---|---:|")
    for name, us in timings(a.n):
        print(f"| {name} | {us:.1f} |")
    print()
    print(f"seeds {a.seeds}, {a.duration:.0f} s flights; NEES: 7 dof (position, velocity, yaw), "
          "sampled every 5 s")
    print("| mode | NLOS | slam/pose | horiz. RMSE mean (m) | worst seed (m) | yaw RMSE (deg) | z RMSE (m) "
          "| mean NEES (7) | UWB gated/failed per run | run time (s) |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for mode, nlos, slam, h, hm, y, zr, n7, g, wall in accuracy(a.seeds, a.duration):
        yn = {False: "no", True: "yes"}
        print(f"| {mode} | {yn[nlos]} | {yn[slam]} | {h:.3f} | {hm:.3f} | {y:.2f} "
              f"| {zr:.3f} | {n7:.2f} | {g:.0f} | {wall:.2f} |")
    if a.stack:
        print()
        _print_stack(a.stack_seeds)


def _print_stack(seeds: list[int]) -> None:
    from scipy.stats import chi2

    print(f"real sim + sensors + estimator, map2_obstacles, scripted path, stack seeds {seeds}; NEES: 7 dof, "
          "every 4 s, bounds for the pooled samples")
    print("| mode | NLOS | slam/pose | horiz. RMSE mean (m) | worst seed (m) | yaw RMSE (deg) | z RMSE (m) "
          "| mean NEES (7) [95 % bounds] | UWB rejected per run | wall per flight (s) |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for mode, nlos, slam, h, hm, y, zr, n7, n, rej, wall, done in stack_accuracy(seeds):
        yn = {False: "no", True: "yes"}
        lo, hi = chi2.ppf(0.025, 7 * n) / n, chi2.ppf(0.975, 7 * n) / n
        print(f"| {mode} | {yn[nlos]} | {yn[slam]} | {h:.3f} | {hm:.3f} | {y:.2f} | {zr:.3f} "
              f"| {n7:.2f} [{lo:.2f}, {hi:.2f}] | {rej:.0f} | {wall:.0f}{'' if done else ' (not finished)'} |")


if __name__ == "__main__":
    main()
