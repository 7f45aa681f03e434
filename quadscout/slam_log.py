"""`quadscout slam-log FILE.clf --out poses.tsv [--map-out map.pgm] [--no-loop-closure] [--skip-bad] [--fov-deg D]`

Runs the mapper (services.mapper: the same matcher, grid and pose graph as the live service) over a CARMEN log,
the log's odometry as a motion prior it does not have to trust (services/mapper/prior.py), and writes one line
per scan: `ipc_timestamp x y theta` (m, rad; the robot pose in the map frame, which starts at the first scan's
odometry pose). Poses are written as the scans go (the front end's pose, flushed every 100 scans, so an
interrupted run keeps what it did); at the end the file is replaced by the trajectory the pose graph corrected.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from quadscout.common.geometry import compose_se2, relative_se2
from quadscout.services.mapper.carmen import CarmenParseError, LaserRecord, read_carmen
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams
from quadscout.services.mapper.prior import OdometryPrior


@dataclass
class LogRun:
    """What run_log returns. poses: [(timestamp, robot pose (x, y, theta))] per scan, loop-closure corrected
    when the graph ran; times: per-scan processing time (s); dropped: scans the mapper refused (wrong beam
    count, NaN ranges), with the reason of the first; prior: OdometryPrior verdict counts."""

    mapper: Mapper
    poses: list[tuple[float, np.ndarray]]
    times: list[float]
    dropped: int = 0
    first_drop: str = ""
    prior: dict[str, int] = field(default_factory=dict)

    def __iter__(self):  # (mapper, poses, times) = run_log(...) as before
        return iter((self.mapper, self.poses, self.times))


def log_params(params: MapperParams | None = None, loop_closure: bool | None = None) -> MapperParams:
    """The mapper's parameters for a CARMEN log: range_max at least 80 m (a SICK reading can be up to that;
    the logs mark no return with >= 80 m)."""
    p = params or MapperParams()
    changes = {}
    if p.range_max < 80.0:
        changes["range_max"] = 80.0
    if loop_closure is not None:
        changes["loop_closure"] = bool(loop_closure)
    return MapperParams(**{**p.__dict__, **changes}) if changes else p


def run_log(
    source: str | Iterable[LaserRecord],
    params: MapperParams | None = None,
    fov_deg: float = 180.0,
    start_deg: float | None = None,
    skip_bad: bool = False,
    max_scans: int | None = None,
    loop_closure: bool | None = None,
    on_pose: Callable[[float, np.ndarray], None] | None = None,
) -> LogRun:
    """Map a CARMEN log (a path, or LaserRecords already read). on_pose(timestamp, robot pose) is called per
    scan with the front end's pose as it goes. A scan the mapper refuses (ValueError: wrong beam count...) is
    dropped and counted; a malformed line raises CarmenParseError (file:line) unless skip_bad."""
    params = log_params(params, loop_closure)
    mapper = Mapper(params)
    odo = OdometryPrior(params.max_speed, params.max_yaw_rate)
    records = read_carmen(source, fov_deg, start_deg, skip_bad=skip_bad) if isinstance(source, str) else source
    stamps: list[float] = []
    mounts: list[np.ndarray] = []
    run = LogRun(mapper, [], [])
    n_corr = 0
    for rec in records:
        if max_scans is not None and len(stamps) >= max_scans:
            break
        if mapper.expected_beams is None and mapper.n_scans == 0:
            mapper.expected_beams = rec.ranges.size  # the first scan fixes the beam count
        prior, _ = odo.prior(rec.odom, rec.timestamp, mapper.predict())
        t0 = time.perf_counter()
        try:
            pose, _ = mapper.process_scan(rec.ranges, rec.angles, prior, stamp=rec.timestamp)
        except ValueError as e:
            run.dropped += 1
            if not run.first_drop:
                run.first_drop = f"line {rec.line_no}: {e}"
            continue
        run.times.append(time.perf_counter() - t0)
        if mapper.n_corrections != n_corr:  # the frame moved under the odometry's anchor: carry it along
            n_corr = mapper.n_corrections
            odo.moved(mapper.last_correction)
        odo.matched(pose, rec.timestamp)
        # report the robot pose: laser pose composed with the inverse of the laser's mounting on the robot
        mount = relative_se2(relative_se2(rec.robot_odom, rec.odom), np.zeros(3))
        stamps.append(rec.timestamp)
        mounts.append(mount)
        if on_pose is not None:
            on_pose(rec.timestamp, compose_se2(pose, mount))
    mapper.finish()
    laser = mapper.trajectory()
    run.poses = [(t, compose_se2(p, m)) for t, p, m in zip(stamps, laser, mounts, strict=True)]
    run.prior = dict(odo.counts)
    return run


def _write_poses(path: str, poses: list[tuple[float, np.ndarray]]) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        for ts, p in poses:
            fh.write(f"{ts:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n")
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadscout slam-log", description=" ".join(__doc__.split("\n\n")[1].split()))
    ap.add_argument("log", help="CARMEN log (.clf)")
    ap.add_argument("--out", required=True, help="poses TSV: ipc_timestamp x y theta per scan")
    ap.add_argument("--map-out", help="write the map as ROS map_server PGM (+ YAML beside it)")
    ap.add_argument("--no-loop-closure", action="store_true", help="front end only: no pose graph")
    ap.add_argument("--skip-bad", action="store_true", help="skip malformed laser lines with a warning")
    ap.add_argument("--fov-deg", type=float, default=180.0, help="FLASER field of view (deg), default 180")
    ap.add_argument(
        "--start-deg", type=float, default=None, help="FLASER first beam angle (deg), default -fov/2"
    )
    args = ap.parse_args(argv)
    n_written = 0
    try:
        fh = open(args.out, "w")  # noqa: SIM115 (closed below, also on error, so the poses so far stay)
    except OSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    def on_pose(ts: float, p: np.ndarray) -> None:
        nonlocal n_written
        fh.write(f"{ts:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n")
        n_written += 1
        if n_written % 100 == 0:
            fh.flush()

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            run = run_log(args.log, fov_deg=args.fov_deg, start_deg=args.start_deg, skip_bad=args.skip_bad,
                          loop_closure=not args.no_loop_closure, on_pose=on_pose)
    except (CarmenParseError, OSError) as e:
        fh.close()
        print(f"error: {e}", file=sys.stderr)
        if n_written:
            print(f"{args.out}: the {n_written} scans before it are kept (front-end poses)", file=sys.stderr)
        return 2
    fh.close()
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    mapper, poses, times = run
    if run.dropped:
        print(f"warning: {run.dropped} scans dropped (first: {run.first_drop})", file=sys.stderr)
    _write_poses(args.out, poses)
    if args.map_out:
        from quadscout.common.mapio import save_map_server

        save_map_server(args.map_out, *mapper.occupancy())
    if times:
        t = np.array(times) * 1e3
        g = mapper.backend
        loops = f", {g.n_loops} loops closed, {mapper.n_corrections} map corrections" if g is not None else ""
        print(
            f"{len(poses)} scans, {mapper.n_updates} map updates, {mapper.n_searched} searched wider, "
            f"{mapper.n_rejected} not inserted{loops}; prior {run.prior}; median {np.median(t):.2f} ms/scan, "
            f"mean {t.mean():.2f} ms/scan, {len(times) / t.sum() * 1e3:.0f} scans/s",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
