"""The thesis's entropy (MATLAB entropy() of hist3()) and Shannon's, against hand computations."""

import math

import numpy as np
import pytest

from quadscout.services.metrics import entropy as ent


def h2(f):
    return -f * math.log2(f) - (1 - f) * math.log2(1 - f)


def test_matlab_entropy_follows_im2uint8_imhist():
    # im2uint8: 0 -> 0, 0.5 -> 128, 1 -> 255, 2 -> 255 (saturated): p = (1/4, 1/4, 1/2) -> 1.5 bits
    assert ent.matlab_entropy(np.array([[0.0, 0.5], [1.0, 2.0]])) == pytest.approx(1.5)
    assert ent.matlab_entropy(np.zeros((4, 4))) == 0.0
    # a histogram of counts: every visited bin saturates to 255 whatever its count
    h = np.zeros((10, 10))
    h[0, :3] = [1, 40, 1000]
    assert ent.matlab_entropy(h) == pytest.approx(h2(0.03))


def test_k_of_n_bins_gives_the_binary_entropy():
    # 5 m x 5 m box in 0.5 m bins: N = 100. A line at y = 0.25, x = 0.1..2.4, visits bins ix = 0..4: k = 5
    xy = np.column_stack([np.linspace(0.1, 2.4, 50), np.full(50, 0.25)])
    m = ent.entropy_metrics(xy, None, (0.0, 0.0, 5.0, 5.0), bin_size=0.5)
    assert m["bins_total"] == 100 and m["bins_visited"] == 5
    # hand computation: -(0.05 log2 0.05) - 0.95 log2 0.95 = 0.216096 + 0.070301 = 0.286397
    assert m["H"] == pytest.approx(0.286397, abs=1e-6)
    assert m["H"] == pytest.approx(h2(5 / 100))


def test_sparse_samples_still_visit_every_bin_crossed():
    sparse = np.array([[0.1, 0.25], [2.4, 0.25]])  # two samples 2.3 m apart
    m = ent.entropy_metrics(sparse, None, (0.0, 0.0, 5.0, 5.0), bin_size=0.5)
    assert m["bins_visited"] == 5


def test_hist3_default_is_ten_by_ten_over_the_trajectory_extent():
    diag = np.column_stack([np.linspace(0, 1, 1000), np.linspace(0, 1, 1000)])  # bins (i, i): 10 of 100
    m = ent.entropy_metrics(diag, None, (0.0, 0.0, 50.0, 50.0), bin_size=0.5)
    assert m["H_hist3_default"] == pytest.approx(h2(0.1))


def test_shannon_entropy_of_time_spent():
    # half the time in each of two bins: 1 bit; the thesis's H only sees 2 of 4 bins visited: h2(0.5) = 1 too,
    # so use a box of 8 bins to tell them apart
    t = np.arange(0, 10.01, 0.01)
    xy = np.where(t[:, None] < 5, [[0.25, 0.25]], [[0.75, 0.25]])
    m = ent.entropy_metrics(xy, t, (0.0, 0.0, 2.0, 1.0), bin_size=0.5)
    assert m["H_shannon"] == pytest.approx(1.0, abs=1e-3)
    assert m["H"] == pytest.approx(h2(2 / 8))
    # three quarters of the time in the first bin
    xy = np.where(t[:, None] < 7.5, [[0.25, 0.25]], [[0.75, 0.25]])
    m = ent.entropy_metrics(xy, t, (0.0, 0.0, 2.0, 1.0), bin_size=0.5)
    assert m["H_shannon"] == pytest.approx(h2(0.75), abs=1e-3)
    assert ent.shannon_entropy(np.ones((2, 2))) == pytest.approx(2.0)


def test_box_edges_cover_the_box():
    ex, ey = ent.box_edges((0.0, 0.0, 18.75, 15.0), 0.5)
    assert len(ex) - 1 == 38 and ex[-1] >= 18.75  # 37.5 bins rounds up
    assert len(ey) - 1 == 30 and ey[-1] == pytest.approx(15.0)


def test_empty_trajectory():
    m = ent.entropy_metrics(np.zeros((0, 2)), None, (0.0, 0.0, 1.0, 1.0))
    assert m["H"] == 0.0 and m["bins_visited"] == 0
