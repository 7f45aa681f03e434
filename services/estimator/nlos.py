"""The NLOS screen of one UWB epoch: which ranges look like the direct path to their anchor was blocked.

NLOS (a wall between tag and anchor) makes a range longer and much noisier. Two signs of it, each range
tested against the prediction at the epoch's start, before any of the epoch's updates:

- spread: its anchor's latest `window` normalised innovations y / sqrt(s) have a sample std above
  `nlos_std` (1 for a line-of-sight anchor). A steady state error shifts them alike and does not spread
  them; normalised, the large innovations of an uncertain state right after an outage do not count as
  spread either, so the test never locks UWB out.
- one-sided gate: the range is longer than predicted by more than `nlos_gate` innovation stds. Only used
  while the prediction is better than a range (`one_sided`): right after an outage a true range can be far
  longer than predicted.

For range i with unit line of sight u_i (tag - anchor), the predicted range depends on position and,
through the measurement lag, on velocity: h_i = [u_i, -lag u_i], s_i = h_i P h_i^T + sigma_i^2.

One numba kernel (numpy's fixed cost per call made the Python version ~45 us for six ranges). The
innovation history is a ring per anchor slot: `hist[slot, :]`, `count[slot]` values, the newest at
`head[slot]`.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def nlos_screen(tag, anchors, ranges, sigma, P6, lag, slots, hist, count, head, nlos_std, nlos_gate,
                one_sided, short_gate):
    """Screen one epoch; updates the innovation rings of `slots` in place.

    tag: (3,) predicted tag position at the epoch's start (world, m); anchors: (N, 3) m; ranges, sigma:
    (N,) m; P6: (6, 6) covariance of position and velocity; lag: s from the state's stamp back to the
    measurement; slots: (N,) ring index of each range's anchor.
    Returns (keep (N,) bool, number of ranges far shorter than predicted: y < -short_gate sqrt(s)).
    """
    m = ranges.shape[0]
    window = hist.shape[1]
    keep = np.ones(m, dtype=np.bool_)
    short = 0
    h = np.zeros(6)
    for i in range(m):
        d0 = tag[0] - anchors[i, 0]
        d1 = tag[1] - anchors[i, 1]
        d2 = tag[2] - anchors[i, 2]
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        inv = 1.0 / max(dist, 1e-3)
        h[0], h[1], h[2] = d0 * inv, d1 * inv, d2 * inv
        h[3], h[4], h[5] = -lag * h[0], -lag * h[1], -lag * h[2]
        s = sigma[i] * sigma[i]
        for a in range(6):
            row = 0.0
            for b in range(6):
                row += P6[a, b] * h[b]
            s += h[a] * row
        y = ranges[i] - dist
        sd = np.sqrt(s)
        if y < -short_gate * sd:
            short += 1
        k = slots[i]
        head[k] = (head[k] + 1) % window
        hist[k, head[k]] = y / sd
        count[k] = min(count[k] + 1, window)
        n = count[k]
        nlos = False
        if nlos_std > 0.0 and n >= min(4, window):
            mean = 0.0
            for j in range(n):
                mean += hist[k, (head[k] - j) % window]
            mean /= n
            var = 0.0
            for j in range(n):
                e = hist[k, (head[k] - j) % window] - mean
                var += e * e
            nlos = var / (n - 1) > nlos_std * nlos_std
        if not nlos:
            nlos = one_sided and nlos_gate > 0.0 and y > nlos_gate * sd
        keep[i] = not nlos
    return keep, short


class InnovationRings:
    """Per-anchor rings of normalised innovations for `nlos_screen`; slots are handed out on first use."""

    def __init__(self, window: int) -> None:
        self.window = max(2, int(window))
        self._slot: dict[int, int] = {}
        self.hist = np.zeros((8, self.window))
        self.count = np.zeros(8, dtype=np.int64)
        self.head = np.full(8, -1, dtype=np.int64)

    def slots(self, anchor_ids: list[int]) -> np.ndarray:
        out = np.empty(len(anchor_ids), dtype=np.int64)
        for k, a in enumerate(anchor_ids):
            s = self._slot.get(a)
            if s is None:
                s = self._slot[a] = len(self._slot)
                if s >= len(self.count):  # grow: a building can have many anchors
                    grow = len(self.count)
                    self.hist = np.vstack([self.hist, np.zeros((grow, self.window))])
                    self.count = np.concatenate([self.count, np.zeros(grow, dtype=np.int64)])
                    self.head = np.concatenate([self.head, np.full(grow, -1, dtype=np.int64)])
            out[k] = s
        return out

    def latest(self, anchor: int) -> list[float]:
        """The anchor's normalised innovations, oldest first (for tests and debugging)."""
        s = self._slot.get(anchor)
        if s is None:
            return []
        n, h = int(self.count[s]), int(self.head[s])
        return [float(self.hist[s, (h - j) % self.window]) for j in range(n - 1, -1, -1)]


def warm_up() -> None:
    """Compile (or load from the on-disk cache) the kernel."""
    rings = InnovationRings(4)
    a = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 1.0], [0.0, 5.0, 2.0]])
    nlos_screen(np.ones(3), a, np.full(3, 2.0), np.full(3, 0.1), np.eye(6) * 0.01, 0.01, rings.slots([1, 2, 3]),
                rings.hist, rings.count, rings.head, 1.0, 3.0, True, 3.0)
