"""Repeatability statistics over a list of reports (thesis §4.2.2.5)."""

import math

import pytest

from quadscout.services.metrics.repeatability import flatten_numeric, repeatability, summary


def test_mean_std_cv():
    reports = [
        {"d": 1.0, "entropy": {"H": 0.2}},
        {"d": 2.0, "entropy": {"H": 0.2}},
        {"d": 3.0, "entropy": {"H": 0.2}},
    ]
    r = repeatability(reports)
    assert r["d"]["mean"] == pytest.approx(2.0)
    assert r["d"]["std"] == pytest.approx(1.0)  # sample std, ddof = 1
    assert r["d"]["cv"] == pytest.approx(0.5)
    assert r["entropy.H"]["std"] == pytest.approx(0.0) and r["entropy.H"]["cv"] == pytest.approx(0.0)
    assert r["d"]["values"] == [1.0, 2.0, 3.0]


def test_missing_and_none_values_are_left_out():
    r = repeatability([{"t": 10.0}, {"t": None}, {"x": 1}, {"t": 20.0}], keys=["t"])
    assert r["t"]["n"] == 2 and r["t"]["mean"] == pytest.approx(15.0)
    assert summary([5.0])["std"] == 0.0
    assert math.isnan(summary([0.0, 0.0])["cv"])
    assert summary([])["n"] == 0


def test_flatten_skips_lists_strings_and_bools():
    flat = flatten_numeric({"a": 1, "b": [1, 2], "c": "x", "d": True, "e": {"f": 2.5, "g": None}})
    assert set(flat) == {"a", "e.f", "e.g"}
    assert flat["e.f"] == 2.5 and math.isnan(flat["e.g"])
