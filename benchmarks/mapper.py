"""Mapper benchmark: per-scan time on 1081-beam synthetic scans (the live Hokuyo case), the numba JIT cost, and
on the Intel log, in one go on the same machine: our mapper with and without loop closure and karto's scan
matcher (PyPI karto-scanmatcher, the test extra) on the clean log and on its corrupted variants
(services/mapper/corrupt.py): relative pose error, ms per scan, CPU seconds.

    python benchmarks/mapper.py [--intel DIR] [--repeats N] [--scans N] [--seeds 0 1] [--no-karto] [--intel-only]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from quadscout.common.geometry import relative_se2, wrap_angle
from quadscout.datasets import intel_lab
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.lidar2d import segment_ranges  # noqa: E402  (the mapper tests' hand-made LIDAR)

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
        r = np.abs(segment_ranges(true, ang, SEGMENTS) + rng.normal(0, 0.01, ang.size))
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
        "import time,numpy as np;t=time.perf_counter();from quadscout.services.mapper.mapper import Mapper;"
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


def karto_run(records, max_buffer: int = 70, buffer_distance: float = 20.0, min_travel: float = 0.2,
               min_heading: float = 0.1745) -> tuple[list[tuple[float, np.ndarray]], list[float]]:
    """OpenKarto's scan matcher (PyPI karto-scanmatcher) as karto's sequential front end: each scan matched
    against the running buffer (the last `max_buffer` scans that moved `min_travel` m or `min_heading` rad,
    within `buffer_distance` m of path), prior = the last match composed with the odometry step (OpenKarto's
    defaults; ScanMatcherConfig's defaults: 1 cm grid, 0.3 m / 20 deg search). Returns poses and per-scan
    seconds."""
    import karto_scanmatcher as K

    from quadscout.common.geometry import compose_se2

    r0 = records[0]
    cfg = K.LaserScanConfig(float(r0.angles[0]), float(r0.angles[-1]), float(r0.angles[1] - r0.angles[0]), 0.0,
                            80.0, 40.0, "laser")
    w = K.Wrapper(K.ScanMatcherConfig())
    buf: list = []
    path: list[float] = []
    out, times = [], []
    pose = prev_odom = last_kept = None
    travelled = 0.0
    for i, r in enumerate(records):
        rng = [float(x) if np.isfinite(x) else 81.0 for x in r.ranges]
        prior = r.odom.copy() if prev_odom is None else compose_se2(pose, relative_se2(prev_odom, r.odom))
        p2 = K.Pose2(*map(float, prior))
        t0 = time.perf_counter()
        sc = K.LocalizedRangeScan(cfg, rng, p2, p2, i, float(r.timestamp))
        if buf:
            bp = w.match_scan(sc, buf, True, True).best_pose
            pose = np.array([bp.x, bp.y, bp.yaw])
        else:
            pose = prior
        sc.corrected_pose = K.Pose2(*map(float, pose))
        if last_kept is None or (np.hypot(*(pose[:2] - last_kept[:2])) >= min_travel
                                 or abs(wrap_angle(float(pose[2] - last_kept[2]))) >= min_heading):
            if last_kept is not None:
                travelled += float(np.hypot(*(pose[:2] - last_kept[:2])))
            buf.append(sc)
            path.append(travelled)
            last_kept = pose.copy()
            while len(buf) > max_buffer or (path and travelled - path[0] > buffer_distance):
                buf.pop(0)
                path.pop(0)
        times.append(time.perf_counter() - t0)
        prev_odom = r.odom
        out.append((r.timestamp, pose.copy()))
    return out, times


def intel_table(args) -> None:
    from quadscout.services.mapper.carmen import read_carmen
    from quadscout.services.mapper.corrupt import corrupt
    from quadscout.slam_eval import load_relations, relative_pose_error
    from quadscout.slam_log import run_log

    d = Path(args.intel)
    records = list(read_carmen(str(d / "intel-lab-first5505.clf")))[: args.scans]
    rel = load_relations(str(d / "intel.relations"))

    def rpe(poses):
        r = relative_pose_error(np.array([p[0] for p in poses]), np.array([p[1] for p in poses]), rel)
        return r

    print(f"\nIntel Research Lab, first {len(records)} scans (180 beams), default parameters; RPE over the "
          "benchmark's relations (m / deg), per-scan wall ms (median, mean), CPU s of the whole run")
    print(f"{'input':<22} {'mapper':<18} {'RPE m':>8} {'RPE deg':>8} {'median':>7} {'mean':>7} {'CPU s':>6} "
          f"{'loops':>6} {'searched':>8} {'rejected':>8}")
    ref = run_log(records, loop_closure=False).mapper.trajectory()
    inputs = [("clean", records)]
    for name in ("stalls", "heading_jumps", "drop"):
        for seed in args.seeds:
            inputs.append((f"{name} s{seed}", corrupt(records, name, seed)))
    inputs += [("noise x10", corrupt(records, "noise", 0, ref)), ("no odometry", corrupt(records, "no_odometry", 0))]
    for label, recs in inputs:
        for lc in (True, False):
            c0 = time.process_time()
            run = run_log(recs, loop_closure=lc)
            cpu = time.process_time() - c0
            r = rpe(run.poses)
            t = np.array(run.times) * 1e3
            m = run.mapper
            loops = m.backend.n_loops if m.backend is not None else 0
            print(f"{label:<22} {'ours, loop closure' if lc else 'ours, front end':<18} {r.trans_mean:8.4f} "
                  f"{r.rot_mean_deg:8.3f} {np.median(t):7.2f} {t.mean():7.2f} {cpu:6.1f} {loops:6d} "
                  f"{m.n_searched:8d} {m.n_rejected:8d}", flush=True)
        if args.karto and (label in ("clean", "noise x10", "no odometry") or label.endswith(f"s{args.seeds[0]}")):
            c0 = time.process_time()
            poses, times = karto_run(recs)
            cpu = time.process_time() - c0
            r = rpe(poses)
            t = np.array(times) * 1e3
            print(f"{label:<22} {'karto matcher':<18} {r.trans_mean:8.4f} {r.rot_mean_deg:8.3f} "
                  f"{np.median(t):7.2f} {t.mean():7.2f} {cpu:6.1f} {'':>6} {'':>8} {'':>8}", flush=True)
    print(f"(RPE over the relations with both ends among the scans: {rpe([(r.timestamp, r.odom) for r in records]).n}"
          " for the whole input; odometry alone: "
          f"{rpe([(r.timestamp, r.odom) for r in records]).trans_mean:.3f} m)")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--intel", default=str(intel_lab()), help="folder of the Intel lab log and relations")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scans", type=int, default=None, help="only the first N scans of Intel")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--no-karto", dest="karto", action="store_false", help="leave out karto's matcher")
    ap.add_argument("--intel-only", action="store_true", help="only the Intel table")
    args = ap.parse_args()
    if not args.intel_only:
        synthetic_section(args)
    intel_table(args)
    return 0


def synthetic_section(args) -> None:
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


if __name__ == "__main__":
    raise SystemExit(main())
