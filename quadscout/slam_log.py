"""`quadscout slam-log FILE.clf --out poses.tsv [--map-out map.pgm] [--skip-bad] [--fov-deg D]`

Runs the mapper (services.mapper.Mapper: the same matcher and grid as the live service) over a CARMEN log, the
log's odometry as the motion prior, and writes one line per scan: `ipc_timestamp x y theta` (m, rad; the robot
pose in the map frame, which starts at the first scan's odometry pose).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from quadscout.common.geometry import compose_se2, relative_se2
from quadscout.services.mapper.carmen import CarmenParseError, read_carmen
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams


def run_log(
    path: str,
    params: MapperParams | None = None,
    fov_deg: float = 180.0,
    start_deg: float | None = None,
    skip_bad: bool = False,
    max_scans: int | None = None,
) -> tuple[Mapper, list[tuple[float, np.ndarray]], list[float]]:
    """Map a CARMEN log. Returns the mapper, [(timestamp, robot pose)] per scan and the per-scan times (s)."""
    params = params or MapperParams()
    if params.range_max < 80.0:
        # CARMEN logs mark no-return with >= 80 m; a real reading can be up to that
        params = MapperParams(**{**params.__dict__, "range_max": 80.0})
    mapper = Mapper(params)
    out: list[tuple[float, np.ndarray]] = []
    times: list[float] = []
    prev_odom = None
    pose = None
    for rec in read_carmen(path, fov_deg, start_deg, skip_bad=skip_bad):
        if max_scans is not None and len(out) >= max_scans:
            break
        prior = rec.odom.copy() if prev_odom is None else compose_se2(pose, relative_se2(prev_odom, rec.odom))
        t0 = time.perf_counter()
        pose, _ = mapper.process_scan(rec.ranges, rec.angles, prior, stamp=rec.timestamp)
        times.append(time.perf_counter() - t0)
        prev_odom = rec.odom
        # report the robot pose: laser pose composed with the inverse of the laser's mounting on the robot
        mount = relative_se2(rec.robot_odom, rec.odom)
        robot = compose_se2(pose, relative_se2(mount, np.zeros(3)))
        out.append((rec.timestamp, robot))
    return mapper, out, times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadscout slam-log", description=__doc__.splitlines()[2])
    ap.add_argument("log", help="CARMEN log (.clf)")
    ap.add_argument("--out", required=True, help="poses TSV: ipc_timestamp x y theta per scan")
    ap.add_argument("--map-out", help="write the map as ROS map_server PGM (+ YAML beside it)")
    ap.add_argument("--skip-bad", action="store_true", help="skip malformed laser lines with a warning")
    ap.add_argument("--fov-deg", type=float, default=180.0, help="FLASER field of view (deg), default 180")
    ap.add_argument(
        "--start-deg", type=float, default=None, help="FLASER first beam angle (deg), default -fov/2"
    )
    args = ap.parse_args(argv)
    try:
        mapper, poses, times = run_log(
            args.log, fov_deg=args.fov_deg, start_deg=args.start_deg, skip_bad=args.skip_bad
        )
    except CarmenParseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    with open(args.out, "w") as fh:
        for ts, p in poses:
            fh.write(f"{ts:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n")
    if args.map_out:
        from quadscout.common.mapio import save_map_server

        save_map_server(args.map_out, *mapper.occupancy())
    if times:
        t = np.array(times) * 1e3
        print(
            f"{len(poses)} scans, {mapper.n_updates} map updates, median {np.median(t):.2f} ms/scan, "
            f"mean {t.mean():.2f} ms/scan, {len(times) / t.sum() * 1e3:.0f} scans/s",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
