"""`quadscout slam-eval poses.tsv RELATIONS`: relative pose error of Kümmerle et al. 2009.

poses.tsv: `timestamp x y theta` per line (m, rad). RELATIONS: `t1 t2 dx dy dz roll pitch yaw`, the reference
motion from the pose at t1 to the pose at t2 in the frame of the pose at t1. For each relation with both ends
in the trajectory (timestamps matched within `tol` s), the error is e = delta_ref^-1 ⊕ delta_est with
delta_est = x_t1^-1 ⊕ x_t2; reported: mean and std of |e_xy| (m) and of |e_theta| (deg).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import numpy as np

from quadscout.common.geometry import compose_se2, relative_se2


@dataclass
class RPEResult:
    n: int
    n_total: int
    trans_mean: float
    trans_std: float
    rot_mean_deg: float
    rot_std_deg: float


def load_poses(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps (N,), poses (N, 3)) from a poses TSV; '#' comments and blank lines skipped."""
    d = np.loadtxt(path, comments="#", ndmin=2)
    if d.shape[1] < 4:
        raise ValueError(f"{path}: need 4 columns (t x y theta), got {d.shape[1]}")
    return d[:, 0], d[:, 1:4]


def load_relations(path: str) -> np.ndarray:
    """(M, 8) array t1 t2 dx dy dz roll pitch yaw."""
    d = np.loadtxt(path, comments="#", ndmin=2)
    if d.shape[1] < 8:
        raise ValueError(f"{path}: need 8 columns, got {d.shape[1]}")
    return d[:, :8]


def _lookup(stamps_sorted: np.ndarray, order: np.ndarray, t: np.ndarray, tol: float) -> np.ndarray:
    """Index into the original pose array of each t, -1 if none within tol."""
    k = np.searchsorted(stamps_sorted, t)
    k0 = np.clip(k - 1, 0, len(stamps_sorted) - 1)
    k1 = np.clip(k, 0, len(stamps_sorted) - 1)
    d0 = np.abs(stamps_sorted[k0] - t)
    d1 = np.abs(stamps_sorted[k1] - t)
    best = np.where(d0 <= d1, k0, k1)
    ok = np.minimum(d0, d1) <= tol
    return np.where(ok, order[best], -1)


def relative_pose_error(
    stamps: np.ndarray, poses: np.ndarray, relations: np.ndarray, tol: float = 1e-3
) -> RPEResult:
    """The benchmark's errors over relations whose two timestamps are in the trajectory."""
    order = np.argsort(stamps, kind="stable")
    ss = stamps[order]
    i1 = _lookup(ss, order, relations[:, 0], tol)
    i2 = _lookup(ss, order, relations[:, 1], tol)
    use = (i1 >= 0) & (i2 >= 0)
    et, er = [], []
    for a, b, rel in zip(i1[use], i2[use], relations[use], strict=True):
        est = relative_se2(poses[a], poses[b])
        ref = np.array([rel[2], rel[3], rel[7]])
        e = compose_se2(relative_se2(ref, np.zeros(3)), est)  # ref^-1 ⊕ est
        et.append(math.hypot(e[0], e[1]))
        er.append(abs(math.degrees(e[2])))
    if not et:
        return RPEResult(0, len(relations), math.nan, math.nan, math.nan, math.nan)
    et_a, er_a = np.array(et), np.array(er)
    return RPEResult(
        len(et), len(relations), float(et_a.mean()), float(et_a.std()), float(er_a.mean()), float(er_a.std())
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="quadscout slam-eval", description="relative pose error (Kümmerle et al. 2009)"
    )
    ap.add_argument("poses", help="TSV: timestamp x y theta")
    ap.add_argument("relations", help="relations file: t1 t2 dx dy dz roll pitch yaw")
    ap.add_argument("--tol", type=float, default=1e-3, help="timestamp match tolerance (s)")
    args = ap.parse_args(argv)
    try:
        t, p = load_poses(args.poses)
        rel = load_relations(args.relations)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    r = relative_pose_error(t, p, rel, args.tol)
    if r.n == 0:
        print(f"error: none of the {r.n_total} relations has both ends in {args.poses}", file=sys.stderr)
        return 1
    print(f"relations used: {r.n} of {r.n_total}")
    print(f"translational error: {r.trans_mean:.4f} +- {r.trans_std:.4f} m")
    print(f"rotational error:    {r.rot_mean_deg:.4f} +- {r.rot_std_deg:.4f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
