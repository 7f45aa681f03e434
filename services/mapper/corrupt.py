"""Deliberately corrupted variants of a CARMEN log, to test that the mapper holds when its prior does not.

Each variant models a failure a real logging stack shows (services/mapper/prior.py), applied to the
LaserRecords of a log with a seeded generator:

- `stalls`: at `n` random places the odometry stalls for 1–8 scans (the same reading repeated) and then
  catches up in one jump (the reading it should have had);
- `heading_jumps`: at `n` random places the odometry's frame turns by ±90° about the robot (a gyro or
  compass reset): from there on every reading is the rotated one, so the step at that scan is a 90° jump and
  the steps after it are as good as before;
- `drop`: a fraction of the scans is missing;
- `noise`: the odometry's error ×k: each step's deviation from a reference trajectory (a clean run of the
  mapper, never the benchmark's relations) is multiplied by k;
- `no_odometry`: every reading is zero (a log without odometry).

The laser pose and the robot pose of a record get the same change (their mounting offset is kept).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from quadscout.common.geometry import compose_se2, relative_se2
from quadscout.services.mapper.carmen import LaserRecord

VARIANTS = ("stalls", "heading_jumps", "drop", "noise", "no_odometry")


def _replace(rec: LaserRecord, odom: np.ndarray) -> LaserRecord:
    """The record with its laser pose set to `odom` and its robot pose moved along (mounting kept)."""
    mount = relative_se2(rec.odom, rec.robot_odom)
    return dataclasses.replace(rec, odom=np.asarray(odom, np.float64), robot_odom=compose_se2(odom, mount))


def stalls(records: list[LaserRecord], rng: np.random.Generator, n: int = 30,
           max_len: int = 8) -> list[LaserRecord]:
    out = list(records)
    for start in rng.choice(np.arange(1, len(out) - max_len - 1), size=n, replace=False):
        length = int(rng.integers(1, max_len + 1))
        held = out[start - 1].odom
        for k in range(start, start + length):
            out[k] = _replace(out[k], held.copy())
    return out


def heading_jumps(records: list[LaserRecord], rng: np.random.Generator, n: int = 5) -> list[LaserRecord]:
    out = list(records)
    for start in sorted(rng.choice(np.arange(1, len(out)), size=n, replace=False)):
        turn = math.pi / 2 * (1 if rng.random() < 0.5 else -1)
        pivot = out[start - 1].odom
        # the odometry frame turns about the pose of the scan before: o' = pivot ⊕ R(turn) (pivot⁻¹ ⊕ o)
        spin = np.array([0.0, 0.0, turn])
        for k in range(start, len(out)):
            rel = relative_se2(pivot, out[k].odom)
            out[k] = _replace(out[k], compose_se2(compose_se2(pivot, spin), rel))
    return out


def drop(records: list[LaserRecord], rng: np.random.Generator, fraction: float = 0.05) -> list[LaserRecord]:
    keep = rng.random(len(records)) >= fraction
    keep[0] = True
    return [r for r, k in zip(records, keep, strict=True) if k]


def noise(records: list[LaserRecord], reference: list[np.ndarray], factor: float = 10.0) -> list[LaserRecord]:
    """Odometry whose per-step error against `reference` (laser poses, one per record) is `factor` times the
    log's: step' = ref_step ⊕ (ref_step⁻¹ ⊕ odom_step)·factor, integrated from the first reading."""
    if len(reference) != len(records):
        raise ValueError(f"reference has {len(reference)} poses for {len(records)} records")
    out = [records[0]]
    o = records[0].odom.copy()
    for k in range(1, len(records)):
        step = relative_se2(records[k - 1].odom, records[k].odom)
        ref = relative_se2(reference[k - 1], reference[k])
        err = relative_se2(ref, step) * factor
        o = compose_se2(o, compose_se2(ref, err))
        out.append(_replace(records[k], o))
    return out


def no_odometry(records: list[LaserRecord]) -> list[LaserRecord]:
    return [_replace(r, np.zeros(3)) for r in records]


def corrupt(records: list[LaserRecord], variant: str, seed: int,
            reference: list[np.ndarray] | None = None) -> list[LaserRecord]:
    """The `variant` (one of VARIANTS) of `records` with the default strengths above; `reference` (laser
    poses of a clean run, one per record) is needed by "noise"."""
    rng = np.random.default_rng(seed)
    if variant == "stalls":
        return stalls(records, rng)
    if variant == "heading_jumps":
        return heading_jumps(records, rng)
    if variant == "drop":
        return drop(records, rng)
    if variant == "noise":
        if reference is None:
            raise ValueError("the noise variant needs a reference trajectory")
        return noise(records, reference)
    if variant == "no_odometry":
        return no_odometry(records)
    raise ValueError(f"unknown variant {variant!r}; one of {', '.join(VARIANTS)}")
