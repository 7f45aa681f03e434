import math

import numpy as np
import pytest

from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.matcher import interp_with_gradient, match, normal_equations


def test_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    prob = rng.random((30, 40)).astype(np.float32)
    ox, oy, res = -1.0, 2.0, 0.05
    h = 1e-6
    for _ in range(200):
        px = ox + rng.uniform(2 * res, 38 * res)
        py = oy + rng.uniform(2 * res, 28 * res)
        m, gx, gy, inside = interp_with_gradient(prob, ox, oy, res, px, py)
        assert inside
        fx = (
            interp_with_gradient(prob, ox, oy, res, px + h, py)[0]
            - interp_with_gradient(prob, ox, oy, res, px - h, py)[0]
        ) / (2 * h)
        fy = (
            interp_with_gradient(prob, ox, oy, res, px, py + h)[0]
            - interp_with_gradient(prob, ox, oy, res, px, py - h)[0]
        ) / (2 * h)
        # the bilinear patch is smooth inside a cell; skip points within h of a cell edge
        ux, uy = (px - ox) / res - 0.5, (py - oy) / res - 0.5
        if min(ux % 1, 1 - ux % 1, uy % 1, 1 - uy % 1) < 1e-3:
            continue
        assert gx == pytest.approx(fx, rel=1e-4, abs=1e-4)
        assert gy == pytest.approx(fy, rel=1e-4, abs=1e-4)


def test_interpolation_hits_cell_centres_and_is_outside_at_edges():
    prob = np.arange(12, dtype=np.float32).reshape(3, 4)
    m, *_, inside = interp_with_gradient(prob, 0.0, 0.0, 1.0, 2.5, 1.5)  # centre of cell ix=2, iy=1
    assert inside and m == pytest.approx(prob[1, 2])
    assert not interp_with_gradient(prob, 0.0, 0.0, 1.0, 3.9, 1.5)[3]


def test_pose_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    prob = rng.random((60, 60)).astype(np.float32)
    sx, sy = rng.uniform(-0.8, 0.8, 50), rng.uniform(-0.8, 0.8, 50)
    x, y, yaw = 1.5, 1.5, 0.3
    # g = J^T r with r = 1 - M; so d(sum r^2 / 2)/dxi = -g: compare with finite differences of the cost
    _, g, _, n = normal_equations(prob, 0.0, 0.0, 0.05, sx, sy, x, y, yaw)
    assert n == 50

    def cost(p):
        return 0.5 * normal_equations(prob, 0.0, 0.0, 0.05, sx, sy, *p)[2]

    e = 1e-7
    for k in range(3):
        d = np.zeros(3)
        d[k] = e
        fd = (cost(np.array([x, y, yaw]) + d) - cost(np.array([x, y, yaw]) - d)) / (2 * e)
        assert -g[k] == pytest.approx(fd, rel=1e-3, abs=1e-3)


@pytest.mark.parametrize(
    "offset",
    [
        (0.10, 0.0, 0.0),
        (0.0, -0.15, 0.0),
        (0.0, 0.0, 0.08),
        (0.2, 0.12, -0.1),
        (-0.25, 0.2, 0.05),
        (0.3, 0.3, 0.15),
    ],
)
def test_matcher_recovers_known_offset(room, hokuyo_angles, offset):
    true = np.array([2.0, 1.4, 0.3])
    m = Mapper()
    m.process_scan(room(true, hokuyo_angles), hokuyo_angles, true)  # first scan builds the map at the truth
    pose2 = true + np.array([0.04, 0.03, 0.02])
    est, cov = m.process_scan(room(pose2, hokuyo_angles), hokuyo_angles, pose2 + np.array(offset))
    # a map from one scan is exact only to its cells: the optimum lies within half a 5 cm cell of the truth
    assert math.hypot(est[0] - pose2[0], est[1] - pose2[1]) < 0.03
    assert abs(est[2] - pose2[2]) < math.radians(0.5)
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)
    assert np.sqrt(cov[0, 0]) < 0.05 and np.sqrt(cov[2, 2]) < 0.05


def test_match_without_map_information_keeps_prior():
    prob = np.full((50, 50), 0.5, np.float32)  # unknown everywhere: no gradient
    sx, sy = np.ones(30), np.linspace(-1, 1, 30)
    pose, H, ssq, n, _ = match([(prob, 0.0, 0.0, 0.05)], sx, sy, np.array([1.2, 1.2, 0.1]))
    assert np.allclose(pose, [1.2, 1.2, 0.1])
