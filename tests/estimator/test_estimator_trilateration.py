"""Weighted least-squares trilateration (thesis eq. 3.43)."""

import numpy as np
import pytest

from quadscout.services.estimator.trilateration import trilaterate, warm_up

ANCHORS = np.array([[0.0, 0.0, 0.3], [12.0, 0.0, 2.5], [12.0, 8.0, 0.4], [0.0, 8.0, 2.2], [6.0, -0.5, 1.5]])


def _ranges(p, anchors=ANCHORS):
    return np.linalg.norm(anchors - p, axis=1)


@pytest.mark.parametrize("z_fixed", [0.5, None])
def test_exact_ranges_give_exact_position(z_fixed):
    p = np.array([3.3, 5.1, 0.5])
    fix = trilaterate(ANCHORS, _ranges(p), z_fixed=z_fixed)
    assert fix is not None and fix.ok
    assert np.allclose(fix.position, p, atol=1e-6)
    assert fix.dim == (2 if z_fixed is not None else 3)
    assert fix.chi2 < 1e-8


def test_three_anchors_2d():
    p = np.array([4.0, 2.0, 0.5])
    fix = trilaterate(ANCHORS[:3], _ranges(p, ANCHORS[:3]), z_fixed=0.5)
    assert fix is not None and fix.dof == 1
    assert np.allclose(fix.position[:2], p[:2], atol=1e-6)


def test_too_few_or_degenerate_is_none():
    p = np.array([4.0, 2.0, 0.5])
    assert trilaterate(ANCHORS[:2], _ranges(p, ANCHORS[:2]), z_fixed=0.5) is None
    assert trilaterate(ANCHORS[:3], _ranges(p, ANCHORS[:3]), z_fixed=None) is None  # 3 spheres: 2 points
    line = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.0, 1.0], [3.0, 0.0, 1.0]])
    assert trilaterate(line, _ranges(p, line), z_fixed=0.5) is None


@pytest.mark.parametrize("weight_power", [0.0, 1.0, 2.0])
def test_covariance_matches_monte_carlo(weight_power):
    rng = np.random.default_rng(3)
    p = np.array([2.5, 6.0, 0.5])
    sols = []
    fix0 = trilaterate(ANCHORS, _ranges(p), sigma0=0.1, weight_power=weight_power, z_fixed=0.5)
    for _ in range(1500):
        r = _ranges(p) + rng.normal(0, 0.1, len(ANCHORS))
        f = trilaterate(ANCHORS, r, sigma0=0.1, weight_power=weight_power, z_fixed=0.5,
                        residual_prob=0.999999)
        sols.append(f.position[:2])
    emp = np.cov(np.array(sols).T)
    # the sandwich covariance is right for any weights: each variance within 15 % (1500 draws: ~4 % std)
    assert np.allclose(np.diag(emp), np.diag(fix0.cov), rtol=0.15)
    assert abs(np.mean(np.array(sols), axis=0) - p[:2]).max() < 0.01


def test_inverse_distance_weights_help_when_far_anchors_are_worse():
    """With noise growing with distance, weighting near anchors more (thesis 4.1.2.4) lowers the error."""
    p = np.array([1.5, 1.5, 0.5])
    covs = {}
    for k in (0.0, 2.0):
        f = trilaterate(ANCHORS, _ranges(p), sigma0=0.02, sigma_per_m=0.03, weight_power=k,
                        z_fixed=0.5)
        covs[k] = np.trace(f.cov)
    assert covs[2.0] < covs[0.0]


def test_outlier_dropped_with_redundancy():
    anchors = np.vstack([ANCHORS, [[6.0, 8.5, 0.9]]])
    p = np.array([5.0, 3.0, 0.5])
    r = _ranges(p, anchors) + np.random.default_rng(1).normal(0, 0.05, len(anchors))
    r[2] += 2.0  # NLOS
    fix = trilaterate(anchors, r, sigma0=0.05, z_fixed=0.5)
    assert fix.ok and not fix.used[2] and fix.used.sum() == len(anchors) - 1
    assert np.linalg.norm(fix.position[:2] - p[:2]) < 0.15


def test_outlier_with_one_dof_is_flagged_not_hidden():
    p = np.array([5.0, 3.0, 0.5])
    r = _ranges(p, ANCHORS[:3])
    r[0] += 2.0
    fix = trilaterate(ANCHORS[:3], r, sigma0=0.05, z_fixed=0.5)
    assert fix is not None and not fix.ok


def test_warm_up_compiles_both_kernels_and_solves_its_geometry():
    fix2d, fix3d = warm_up()  # compiles / loads both kernels
    assert fix2d is not None and fix2d.ok and fix2d.cov.shape == (2, 2)
    assert fix3d is not None and fix3d.ok and fix3d.cov.shape == (3, 3)
    assert fix2d.position == pytest.approx([2.0, 2.0, 1.0], abs=1e-6)
    assert fix3d.position == pytest.approx([2.0, 2.0, 1.0], abs=1e-6)
