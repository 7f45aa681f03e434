"""metrics: measures a run against ground truth (thesis §4.2.2 and ours). See docs/metrics.md."""

from quadscout.services.metrics.accumulator import MetricsAccumulator, TruthGrids
from quadscout.services.metrics.params import MetricsParams
from quadscout.services.metrics.repeatability import repeatability

__all__ = ["MetricsAccumulator", "MetricsParams", "TruthGrids", "repeatability"]
