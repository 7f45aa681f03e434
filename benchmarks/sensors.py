"""Sensor-model cost on map2_obstacles: `python benchmarks/sensors.py [--map M] [--n N]`.

Prints a table: one 1081-ray LIDAR scan with each ray-casting backend (median, p95 over N scans from random
poses in the reachable free space, tilted up to 15°), and one reading of each other sensor (numba backend),
plus the sensors' share of one simulated second (200 IMU + 40 scans + 20 sonar + 10 UWB).
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from quadscout.common.geometry import rpy_to_quat
from quadscout.common.world import load_world
from quadscout.services.sensors.lidar import Lidar
from quadscout.services.sensors.params import SensorsParams
from quadscout.services.sensors.raycast import PybulletRaycaster, Raycaster
from quadscout.services.sensors.suite import SensorSuite


def poses(world, n, rng):
    spec, reach = world.reachable_free((world.starts[0].x, world.starts[0].y), 0.25, clearance=0.5)
    iy, ix = np.nonzero(reach)
    k = rng.integers(0, len(ix), n)
    xs, ys = spec.cell_to_world(ix[k], iy[k])
    out = []
    for x, y in zip(xs, ys, strict=True):
        r, p = rng.uniform(-0.26, 0.26, 2)
        q = rpy_to_quat(r, p, rng.uniform(-np.pi, np.pi))
        out.append((np.array([x, y, rng.uniform(0.5, 2.0)]), q))
    return out


def timeit(f, args_list):
    ts = []
    for a in args_list:
        t0 = time.perf_counter()
        f(*a)
        ts.append(time.perf_counter() - t0)
    ts = np.array(ts) * 1e3
    return float(np.median(ts)), float(np.percentile(ts, 95))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--map", default="map2_obstacles")
    ap.add_argument("--n", type=int, default=1000)
    args = ap.parse_args()
    world = load_world(args.map)
    rng = np.random.default_rng(0)
    P = poses(world, args.n, rng)
    rows = []
    lp = SensorsParams().lidar
    for name, rc in (("numba", Raycaster(world)), ("pybullet rayTestBatch", PybulletRaycaster(world))):
        lidar = Lidar(rc, lp)
        lidar.scan(*P[0], np.random.default_rng(0))  # JIT / warm-up
        n = args.n if name == "numba" else min(args.n, 200)
        g = np.random.default_rng(1)
        med, p95 = timeit(lambda pos, q, lidar=lidar, g=g: lidar.scan(pos, q, g), P[:n])
        rows.append((f"scan 1081 rays ({name})", med, p95))
    suite = SensorSuite(world, SensorsParams(), seed=0)
    suite.scan(*P[0])
    suite.sonar(*P[0])
    suite.uwb(*P[0])
    zero = np.zeros(3)
    imu_args = [(i * 0.005, zero, zero, q) for i, (_, q) in enumerate(P)]
    rows.append(("imu sample", *timeit(suite.imu, imu_args)))
    rows.append(("sonar reading (9 rays)", *timeit(suite.sonar, P)))
    uwb_name = f"uwb cycle ({len(world.anchors)} anchors)"
    rows.append((uwb_name, *timeit(suite.uwb, P)))
    med = {r[0]: r[1] for r in rows}
    per_sim_s = (
        200 * med["imu sample"]
        + 40 * med["scan 1081 rays (numba)"]
        + 20 * med["sonar reading (9 rays)"]
        + 10 * med[uwb_name]
    )
    print(f"# sensors benchmark: {args.map}, {args.n} random tilted poses; {platform.machine()}, "
          f"Python {platform.python_version()}")
    print(f"| {'operation':<38} | {'median ms':>10} | {'p95 ms':>10} |")
    print(f"|{'-' * 40}|{'-' * 12}|{'-' * 12}|")
    for name, m, p in rows:
        print(f"| {name:<38} | {m:>10.4f} | {p:>10.4f} |")
    print(f"| {'all sensors, 1 s of sim time':<38} | {per_sim_s:>10.2f} | {'':>10} |")
    print(f"\nmax real-time factor of the sensors alone ≈ {1000.0 / per_sim_s:.0f}x")


if __name__ == "__main__":
    main()
