"""CARMEN log reader: FLASER and ROBOTLASER1 lines (other message types are ignored).

FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname logger_timestamp
    No angles in the line: by default a 180 deg field, beams evenly spaced from -90 deg to +90 deg with both
    ends included (the SICK LMS of the classic logs); `fov_deg` / `start_deg` override it. x y theta is the
    laser pose by the robot's odometry (what we use as motion prior).
ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode n r_1..r_n n_rem rem_1..
    laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv forward_safety side_safety turn_axis
    ipc_timestamp ipc_hostname logger_timestamp
    Angles are start_angle + i * angular_res (rad). The laser pose is the motion prior; robot_pose is kept so
    that the robot pose can be reported.
Readings >= no_return (default 80 m: SICK logs write 81.83) mean no return and become +inf.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np


class CarmenParseError(ValueError):
    """A malformed line; the message names the file line."""


@dataclass
class LaserRecord:
    """One scan. ranges (m, +inf = no return), angles (rad, laser frame), odom: laser pose (x, y, theta) by
    odometry, robot_odom: robot pose by odometry (equal to odom for FLASER), timestamp: ipc_timestamp (s)."""

    line_no: int
    kind: str
    ranges: np.ndarray
    angles: np.ndarray
    odom: np.ndarray
    robot_odom: np.ndarray
    timestamp: float


def flaser_angles(n: int, fov_deg: float = 180.0, start_deg: float | None = None) -> np.ndarray:
    """n beams evenly spaced over fov_deg, both ends included, centred on forward unless start_deg."""
    start = -fov_deg / 2.0 if start_deg is None else start_deg
    return np.radians(np.linspace(start, start + fov_deg, n))


def _parse(
    tok: list[str], line_no: int, fov_deg: float, start_deg: float | None, no_return: float
) -> LaserRecord:
    kind = tok[0]
    if kind == "FLASER":
        n = int(tok[1])
        if n < 2 or len(tok) < 2 + n + 7:
            raise CarmenParseError(f"FLASER with {n} readings needs {2 + n + 9} fields, has {len(tok)}")
        f = [float(v) for v in tok[2 : 2 + n + 7]]
        ranges = np.array(f[:n])
        odom = np.array(f[n : n + 3])
        robot = odom
        ts = f[n + 6]
        angles = flaser_angles(n, fov_deg, start_deg)
    else:  # ROBOTLASER1
        n = int(tok[8])
        head = [float(v) for v in tok[2:8]]
        start, res = head[0], head[2]
        if n < 2 or len(tok) < 9 + n + 1:
            raise CarmenParseError(f"ROBOTLASER1 with {n} readings is too short ({len(tok)} fields)")
        ranges = np.array([float(v) for v in tok[9 : 9 + n]])
        nr = int(tok[9 + n])
        k = 10 + n + nr
        if len(tok) < k + 12:
            raise CarmenParseError(
                f"ROBOTLASER1 with {n} readings and {nr} remissions is too short ({len(tok)} fields)"
            )
        rest = [float(v) for v in tok[k : k + 12]]
        odom = np.array(rest[0:3])
        robot = np.array(rest[3:6])
        ts = rest[11]
        angles = start + res * np.arange(n)
    if not (
        np.isfinite(ranges).all()
        and np.isfinite(odom).all()
        and np.isfinite(robot).all()
        and math.isfinite(ts)
    ):
        raise CarmenParseError("non-finite number")
    if (ranges < 0).any():
        raise CarmenParseError("negative range")
    ranges = np.where(ranges >= no_return, np.inf, ranges)
    return LaserRecord(line_no, kind, ranges, angles, odom, robot, ts)


def read_carmen(
    path: str,
    fov_deg: float = 180.0,
    start_deg: float | None = None,
    no_return: float = 80.0,
    skip_bad: bool = False,
) -> Iterator[LaserRecord]:
    """Scans of a CARMEN log, in file order. A malformed FLASER/ROBOTLASER1 line raises CarmenParseError
    naming the file and line, or, with skip_bad, is skipped with a warning. A last line cut short (no newline
    at its end: the logger was stopped mid-write) is skipped with a warning. A file with binary data (a NUL
    byte) or without a single laser line is a CarmenParseError."""
    with open(path, "rb") as fb:
        head = fb.read(4096)
    nul = head.find(b"\0")
    if nul >= 0:
        raise CarmenParseError(f"{path}: binary data (NUL byte at offset {nul}): not a CARMEN text log")
    n_laser = 0
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line_no, line in enumerate(fh, 1):
            tok = line.split()
            if not tok or tok[0] not in ("FLASER", "ROBOTLASER1"):
                continue
            try:
                rec = _parse(tok, line_no, fov_deg, start_deg, no_return)
            except (ValueError, IndexError) as e:
                msg = f"{path}:{line_no}: malformed {tok[0]} line: {e}"
                if not line.endswith("\n"):
                    warnings.warn(f"{msg} (the last line, cut short: the log ends there)", stacklevel=2)
                    break
                if skip_bad:
                    warnings.warn(msg, stacklevel=2)
                    continue
                raise CarmenParseError(msg) from None
            n_laser += 1
            yield rec
    if n_laser == 0:
        raise CarmenParseError(f"{path}: no FLASER or ROBOTLASER1 line: not a CARMEN laser log (or empty)")
