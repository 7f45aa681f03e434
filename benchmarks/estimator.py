"""Estimator benchmark: cost of each filter step, and accuracy of both UWB modes on synthetic flights.

    python benchmarks/estimator.py [--seeds 4 5 6] [--duration 60]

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

from estimator_synthetic import ANCHOR_IDS, ANCHORS, ScenarioConfig, make_scenario, run  # noqa: E402

from services.estimator.ekf import Estimator  # noqa: E402
from services.estimator.params import EstimatorParams  # noqa: E402
from services.estimator.trilateration import trilaterate  # noqa: E402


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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[4, 5, 6])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--n", type=int, default=3000)
    a = ap.parse_args()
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


if __name__ == "__main__":
    main()
