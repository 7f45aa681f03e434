"""Mapper benchmark: per-scan time on 1081-beam synthetic scans (the live Hokuyo case) and on the Intel log,
scans
per second offline, the relative pose error on Intel, and the numba JIT cost.

    python benchmarks/mapper.py [--intel DIR] [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from quadscout.common.geometry import relative_se2, wrap_angle
from quadscout.datasets import intel_lab
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams

# an office floor 20 m x 12 m: outer walls, a corridor wall with doors, rooms, pillars (not cell-aligned)
SEGMENTS = [
    ((0.013, 0.021), (20.013, 0.021)),
    ((20.013, 0.021), (20.013, 12.021)),
    ((20.013, 12.021), (0.013, 12.021)),
    ((0.013, 12.021), (0.013, 0.021)),
    ((0.013, 6.03), (4.0, 6.03)),
    ((5.0, 6.03), (11.0, 6.03)),
    ((12.0, 6.03), (20.013, 6.03)),
    ((7.02, 6.03), (7.02, 12.021)),
    ((14.03, 6.03), (14.03, 9.0)),
    ((14.03, 10.2), (14.03, 12.021)),
    ((3.0, 2.0), (3.6, 2.0)),
    ((3.6, 2.0), (3.6, 2.6)),
    ((3.6, 2.6), (3.0, 2.6)),
    ((3.0, 2.6), (3.0, 2.0)),
    ((9.0, 2.5), (10.5, 3.7)),
    ((15.0, 1.5), (17.0, 1.5)),
    ((17.0, 1.5), (17.0, 3.0)),
]


def raycast(pose, angles, range_max=30.0):
    x, y, th = pose
    out = np.full(angles.size, np.inf)
    dx, dy = np.cos(angles + th), np.sin(angles + th)
    for (ax, ay), (bx, by) in SEGMENTS:
        ex, ey = bx - ax, by - ay
        den = dx * (-ey) + dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((ax - x) * (-ey) + (ay - y) * ex) / den
            u = (dx * (ay - y) - dy * (ax - x)) / den
        hit = (t > 0) & (u >= 0) & (u <= 1) & (t < range_max)
        out = np.where(hit & (t < out), t, out)
    return out


def synthetic(n_scans=1200, seed=0):
    """A flight along the corridor and back at 1 m/s, 40 Hz, 1081 beams / 270 deg / 30 m, 1 cm range noise,
    a few degrees of roll and pitch, the prior = truth + 2 cm / 0.5 deg noise. Returns timing and error
    arrays."""
    rng = np.random.default_rng(seed)
    ang = np.radians(np.linspace(-135.0, 135.0, 1081))
    s = np.linspace(0, 1, n_scans)
    xs = 1.0 + 17.0 * np.sin(np.pi * s) ** 2
    ys = 4.5 + 0.7 * np.sin(4 * np.pi * s)
    yaw = np.unwrap(np.arctan2(np.gradient(ys), np.gradient(xs)))
    m = Mapper(MapperParams(), expected_beams=1081)
    t_all, err, upd = [], [], []
    prev_true = None
    pose = None
    for k in range(n_scans):
        true = np.array([xs[k], ys[k], yaw[k]])
        r = np.abs(raycast(true, ang) + rng.normal(0, 0.01, ang.size))
        roll, pitch = np.radians(rng.normal(0, 2.0)), np.radians(rng.normal(0, 2.0))
        # rays computed in 2D; a small tilt changes the horizontal ranges by cos(tilt) < 0.1 %
        if prev_true is None:
            prior = true
        else:
            d = relative_se2(prev_true, true)
            c, sn = np.cos(pose[2]), np.sin(pose[2])
            prior = np.array([pose[0] + c * d[0] - sn * d[1], pose[1] + sn * d[0] + c * d[1], pose[2] + d[2]])
            prior = prior + rng.normal(0, [0.02, 0.02, np.radians(0.5)])
        t0 = time.perf_counter()
        pose, _ = m.process_scan(r, ang, prior, roll, pitch, height=1.0)
        t_all.append(time.perf_counter() - t0)
        upd.append(m.n_updates)
        err.append([np.hypot(*(pose[:2] - true[:2])), abs(np.degrees(wrap_angle(float(pose[2] - true[2]))))])
        prev_true = true
    return np.array(t_all), np.array(err), m, np.diff(np.r_[0, upd]) > 0


def jit_cost():
    """Seconds to the first scans in a fresh process: cold (empty numba cache), warm (cache on disk)."""
    code = (
        "import time,numpy as np;t=time.perf_counter();from services.mapper.mapper import Mapper;"
        "a=np.linspace(-2,2,100);m=Mapper();m.process_scan(np.full(100,3.0),a,[0,0,0]);"
        "m.process_scan(np.full(100,3.0),a,[0,0,0]);print(time.perf_counter()-t)"
    )
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for name in ("cold", "warm"):
            env = dict(os.environ, NUMBA_CACHE_DIR=d)
            out[name] = float(
                subprocess.run(
                    [sys.executable, "-c", code],
                    env=env,
                    capture_output=True,
                    text=True,
                    check=True,
                    timeout=300,
                ).stdout.split()[-1]
            )
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--intel", default=str(intel_lab()), help="folder of the Intel lab log and relations")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    jc = jit_cost()
    print(
        f"numba first call (import + first two scans): cold cache {jc['cold']:.1f} s, "
        f"warm cache {jc['warm']:.2f} s"
    )

    print("\n1081-beam synthetic scans (270 deg, 30 m, 40 Hz flight at 1 m/s), per scan, ms")
    print(
        f"{'run':>4} {'median':>7} {'p95':>7} {'max':>7} {'updates':>8} "
        f"{'match only':>10} {'match+update':>12} "
        f"{'mean err m':>10} {'mean err deg':>12}"
    )
    for rep in range(args.repeats):
        t, err, m, was_update = synthetic(seed=rep)
        t, was_update = t[1:] * 1e3, was_update[1:]
        print(
            f"{rep:>4} {np.median(t):7.2f} {np.percentile(t, 95):7.2f} {t.max():7.2f} {m.n_updates:8d} "
            f"{np.median(t[~was_update]):10.2f} {np.median(t[was_update]):12.2f} "
            f"{err[:, 0].mean():10.4f} {err[:, 1].mean():12.3f}"
        )

    clf = os.path.join(args.intel, "intel-lab-first5505.clf")
    if os.path.exists(clf):
        from quadscout.slam_eval import load_relations, relative_pose_error
        from quadscout.slam_log import run_log

        print("\nIntel Research Lab, first 5505 scans (180 beams), default parameters, per scan, ms")
        print(
            f"{'run':>4} {'median':>7} {'p95':>7} {'mean':>7} {'scans/s':>8} "
            f"{'wall s':>7} {'RPE m':>8} {'RPE deg':>8}"
        )
        rel = load_relations(os.path.join(args.intel, "intel.relations"))
        for rep in range(args.repeats):
            t0 = time.perf_counter()
            mapper, poses, times = run_log(clf)
            wall = time.perf_counter() - t0
            t = np.array(times) * 1e3
            r = relative_pose_error(np.array([p[0] for p in poses]), np.array([p[1] for p in poses]), rel)
            print(
                f"{rep:>4} {np.median(t):7.2f} {np.percentile(t, 95):7.2f} {t.mean():7.2f} "
                f"{len(t) / t.sum() * 1e3:8.0f} "
                f"{wall:7.1f} {r.trans_mean:8.4f} {r.rot_mean_deg:8.3f}"
            )
        print(
            f"RPE over {r.n} relations: {r.trans_mean:.4f} +- {r.trans_std:.4f} m, "
            f"{r.rot_mean_deg:.3f} +- {r.rot_std_deg:.3f} deg"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
