"""MetricsParams loads through the config loader and documents every field."""

import dataclasses

import pytest

from quadscout.common.config import ConfigError, build, service_params_class
from quadscout.services.metrics.params import MetricsParams


def test_every_field_is_documented_and_defaults_validate():
    for f in dataclasses.fields(MetricsParams):
        assert f.metadata.get("doc"), f.name
    assert service_params_class("metrics") is MetricsParams
    p = build(
        MetricsParams, {"entropy_bin_size": 0.25, "coverage_thresholds": [0.9, 0.99]}, "x.toml", "metrics"
    )
    assert p.entropy_bin_size == 0.25 and p.coverage_thresholds == (0.9, 0.99)
    with pytest.raises(ConfigError, match="entropy_bin_size"):
        build(MetricsParams, {"entropy_bin_size": 0.0}, "x.toml", "metrics")
