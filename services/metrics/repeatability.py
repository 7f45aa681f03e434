"""Repeatability (thesis §4.2.2.5): how much each metric varies over the start poses.

The thesis measures it "by using other metrics" and shows it as figures; we give, for every numeric metric of
a set of run reports, the mean, the sample standard deviation (ddof = 1; 0 for a single run) and the
coefficient of variation CV = std / |mean| (NaN when the mean is 0).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np


def flatten_numeric(report: Mapping, prefix: str = "") -> dict[str, float]:
    """The report's numeric scalars (no bools, no lists) as {"dotted.key": value}; None → NaN."""
    out: dict[str, float] = {}
    for k, v in report.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_numeric(v, key + "."))
        elif isinstance(v, bool):
            continue
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[key] = float(v)
        elif v is None:
            out[key] = float("nan")
    return out


def summary(values: Iterable[float]) -> dict:
    """{"n", "mean", "std", "cv", "min", "max", "values"} of the finite values (NaN/None ignored)."""
    vals = [float(v) for v in values]
    finite = np.array([v for v in vals if math.isfinite(v)], dtype=float)
    nan = float("nan")
    if len(finite) == 0:
        return {"n": 0, "mean": nan, "std": nan, "cv": nan, "min": nan, "max": nan, "values": vals}
    mean = float(finite.mean())
    std = float(finite.std(ddof=1)) if len(finite) > 1 else 0.0
    return {
        "n": int(len(finite)),
        "mean": mean,
        "std": std,
        "cv": std / abs(mean) if mean != 0 else nan,
        "min": float(finite.min()),
        "max": float(finite.max()),
        "values": vals,
    }


def repeatability(reports: list[Mapping], keys: Iterable[str] | None = None) -> dict[str, dict]:
    """Per metric (dotted key), the summary over the reports (one per start pose).

    keys: the metrics to summarise (default: every numeric key any report has); a key missing from a report
    counts as NaN for it and is left out of that metric's statistics.
    """
    flat = [flatten_numeric(r) for r in reports]
    if keys is None:
        seen: dict[str, None] = {}
        for f in flat:
            seen.update(dict.fromkeys(f))
        keys = list(seen)
    return {k: summary(f.get(k, float("nan")) for f in flat) for k in keys}
