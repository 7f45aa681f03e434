"""metrics: measures a run against ground truth (thesis §4.2.2 and ours). See docs/metrics.md."""

from __future__ import annotations

import importlib
from typing import Any

# Imported when first used: every service's config names metrics.out_dir (explore sets it), and loading a
# config imports this package for its params; the accumulator's numba and scipy would otherwise be seconds of
# every service's start-up.
_EXPORTS = {"MetricsAccumulator": "accumulator", "TruthGrids": "accumulator", "MetricsParams": "params",
            "repeatability": "repeatability"}

__all__ = ["MetricsAccumulator", "MetricsParams", "TruthGrids", "repeatability"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
