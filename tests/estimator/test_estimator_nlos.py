"""The NLOS screen kernel against its definition written out in plain Python, and the 2-D Mahalanobis form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadscout.services.estimator.ekf import mahalanobis2
from quadscout.services.estimator.nlos import InnovationRings, nlos_screen


def reference_screen(tag, A, r, sig, P6, lag, history, ids, window, nlos_std, gate, one_sided, short_gate):
    """The screen as nlos.py's docstring states it, one range at a time."""
    keep, short = [], 0
    for k in range(len(r)):
        d = tag - A[k]
        dist = float(np.linalg.norm(d))
        u = d / max(dist, 1e-3)
        h = np.concatenate([u, -lag * u])
        s = float(h @ P6 @ h) + sig[k] ** 2
        y, sd = r[k] - dist, math.sqrt(s)
        short += y < -short_gate * sd
        hist = history.setdefault(ids[k], [])
        hist.append(y / sd)
        del hist[:-window]
        spread = nlos_std > 0 and len(hist) >= min(4, window) and np.std(hist, ddof=1) > nlos_std
        keep.append(not (spread or (one_sided and gate > 0 and y > gate * sd)))
    return np.array(keep), short


def test_kernel_matches_the_definition_over_many_epochs() -> None:
    rng = np.random.default_rng(3)
    A = rng.uniform(0, 12, size=(6, 3))
    ids = [11, 12, 13, 14, 15, 16]
    rings, history = InnovationRings(6), {}
    kept = 0
    for _ in range(200):
        tag = rng.uniform(2, 10, size=3)
        true = np.linalg.norm(tag - A, axis=1)
        r = true + rng.normal(0, 0.1, 6)
        r[[1, 4]] += rng.uniform(0.0, 2.0, 2)  # two anchors behind walls: long and noisy
        sig = np.full(6, 0.1)
        L = rng.normal(0, 0.05, (6, 6))
        P6 = L @ L.T + 1e-4 * np.eye(6)
        lag, one_sided = float(rng.uniform(0, 0.02)), bool(rng.integers(2))
        got, short = nlos_screen(tag, A, r, sig, P6, lag, rings.slots(ids), rings.hist, rings.count, rings.head,
                                 1.0, 3.0, one_sided, 3.0)
        want, want_short = reference_screen(tag, A, r, sig, P6, lag, history, ids, 6, 1.0, 3.0, one_sided, 3.0)
        assert np.array_equal(got, want) and short == want_short
        kept += int(got[0]) + int(got[2])
    for a in ids:
        assert rings.latest(a) == pytest.approx(history[a])
    assert kept > 300  # the line-of-sight anchors are mostly kept: the test exercises both outcomes


def test_rings_grow_past_their_first_size() -> None:
    rings = InnovationRings(3)
    slots = rings.slots(list(range(20)))
    assert list(slots) == list(range(20)) and rings.hist.shape[0] >= 20
    assert list(rings.slots([5, 19])) == [5, 19]


def test_mahalanobis2_agrees_with_solve() -> None:
    rng = np.random.default_rng(0)
    for n in (1, 2, 3):
        for _ in range(50):
            L = rng.normal(size=(n, n))
            S = L @ L.T + 0.1 * np.eye(n)
            y = rng.normal(size=n)
            assert mahalanobis2(y, S) == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-9)
    with pytest.raises(np.linalg.LinAlgError):
        mahalanobis2(np.ones(2), np.array([[1.0, 1.0], [1.0, 1.0]]))
