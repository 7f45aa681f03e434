"""The motion prior from odometry, which the mapper takes as a hint, not as truth.

Real logging stacks deliver odometry that stalls (the same reading for a few scans, because it arrives slower
than the laser or over a lossy link) and then catches up in one jump, or jumps outright (a heading reset). The
matcher, given such a prior, converges into the wrong basin. `OdometryPrior` turns odometry readings into
priors and says when a reading is not to be used:

- **stall**: a reading identical to the previous one: stale, or the robot stands. The scans tell which:
  if the matched pose has not moved since the reading appeared (less than `still_xy` / `still_yaw`), the
  robot stands and the prior is the last matched pose; if it has, the odometry is stale and there is no
  prior: the mapper predicts with its motion model. A log without odometry (every reading the same) is one
  long stall.
- **catch-up**: the first new reading after a stall is consistent with the last reading *before* it: the
  prior is the pose at the scan where that reading first appeared, composed with the odometry increment
  between the two readings (`anchor ⊕ (o_anchor⁻¹ ⊕ o)`), i.e. the stall's scans are skipped, not summed.
- **jump**: an increment that no vehicle makes in the time since the anchor (faster than `max_speed` or
  `max_yaw_rate` over that time, the time being at least one scan period per scan). No prior, and the reading
  becomes the new anchor (odometry after a reset is again good relative to itself).

- **noisy**: odometry that explains the matched motion worse than the motion model does (the median over
  the last `window` scans of each predictor's miss, in cells and degrees, more than twice the model's): its prior would start the matcher
  farther from the answer than the prediction would, so there is no prior (the mapper predicts) until it is
  better again (by more than twice: the two are close on a smooth path). A clean wheel odometry beats a
  constant-velocity model; one ten times noisier does not.

The scan period is the median spacing of the stamps so far (logged stamps jitter and even run backwards by
a fraction of a period). Pure: no I/O.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from quadscout.common.geometry import compose_se2, relative_se2, wrap_angle

OK, STALL, JUMP, FIRST, NOISY = "ok", "stall", "jump", "first", "noisy"


class OdometryPrior:
    """prior(odom, stamp) before each scan's match, then matched(pose) after it."""

    def __init__(self, max_speed: float, max_yaw_rate: float, still_xy: float = 0.05,
                 still_yaw: float = 0.01745, period_window: int = 64, window: int = 50):
        """max_speed (m/s), max_yaw_rate (rad/s): what the vehicle can do; still_xy (m), still_yaw (rad): a
        matched motion below these is standing (default: one 5 cm cell, 1 deg)."""
        self.max_speed = float(max_speed)
        self.max_yaw_rate = float(max_yaw_rate)
        self.still_xy = float(still_xy)
        self.still_yaw = float(still_yaw)
        self._dts: deque[float] = deque(maxlen=period_window)
        self._last_stamp: float | None = None
        self._anchor_odom: np.ndarray | None = None
        self._anchor_pose: np.ndarray | None = None
        self._anchor_stamp = 0.0
        self._scans_since_anchor = 0
        self._pending_anchor: np.ndarray | None = None  # this scan's reading, if it becomes the anchor
        self._last_pose: np.ndarray | None = None
        self.counts = {OK: 0, STALL: 0, JUMP: 0, FIRST: 0, NOISY: 0}
        self._miss_odom: deque[float] = deque(maxlen=window)
        self._miss_pred: deque[float] = deque(maxlen=window)
        self._odom_guess: np.ndarray | None = None  # what the odometry said for this scan (even if not used)
        self._pred_guess: np.ndarray | None = None

    @property
    def period(self) -> float:
        """Median spacing of the scan stamps seen so far (s); 0 before two scans."""
        return float(np.median(self._dts)) if self._dts else 0.0

    def prior(self, odom, stamp: float, predicted=None) -> tuple[np.ndarray | None, str]:
        """(prior pose (x, y, yaw) in the map frame, or None = no prior, let the mapper predict (a jump); the
        verdict: one of "first", "ok", "stall", "jump"). odom: the reading (x, y, theta), m/rad, in the odometry frame."""
        o = np.asarray(odom, np.float64).reshape(3)
        self._odom_guess = None
        self._pred_guess = None if predicted is None else np.asarray(predicted, np.float64).reshape(3).copy()
        if self._last_stamp is not None and stamp > self._last_stamp:
            self._dts.append(stamp - self._last_stamp)
        self._last_stamp = stamp
        self._scans_since_anchor += 1
        if self._anchor_odom is None:
            self._pending_anchor = o
            return self._verdict(o.copy(), FIRST)
        if np.array_equal(o, self._anchor_odom):
            self._pending_anchor = None
            moved = relative_se2(self._anchor_pose, self._last_pose)
            if math.hypot(moved[0], moved[1]) > self.still_xy or abs(float(wrap_angle(moved[2]))) > self.still_yaw:
                return self._verdict(None, STALL)
            return self._verdict(self._last_pose.copy(), STALL)
        self._pending_anchor = o
        inc = relative_se2(self._anchor_odom, o)
        elapsed = max(stamp - self._anchor_stamp, self._scans_since_anchor * self.period)
        if (math.hypot(inc[0], inc[1]) > self.max_speed * elapsed
                or abs(float(wrap_angle(inc[2]))) > self.max_yaw_rate * elapsed):
            return self._verdict(None, JUMP)
        guess = compose_se2(self._anchor_pose, inc)
        self._odom_guess = guess
        if (len(self._miss_odom) >= 10
                and np.median(self._miss_odom) > 2.0 * np.median(self._miss_pred)):
            return self._verdict(None, NOISY)
        return self._verdict(guess, OK)

    @staticmethod
    def _miss(guess: np.ndarray, pose: np.ndarray) -> float:
        """How far a guess was from the matched pose, in finest cells (5 cm) plus degrees."""
        d = relative_se2(guess, pose)
        return math.hypot(d[0], d[1]) / 0.05 + abs(math.degrees(float(wrap_angle(d[2]))))

    def _verdict(self, prior: np.ndarray | None, kind: str) -> tuple[np.ndarray | None, str]:
        self.counts[kind] += 1
        return prior, kind

    def moved(self, T) -> None:
        """The mapper moved its frame by T (x, y, yaw; a pose-graph correction): so do the stored poses."""
        T = np.asarray(T, np.float64)
        if self._anchor_pose is not None:
            self._anchor_pose = compose_se2(T, self._anchor_pose)
        if self._last_pose is not None:
            self._last_pose = compose_se2(T, self._last_pose)

    def matched(self, pose, stamp: float) -> None:
        """The mapper's pose for the scan just given to prior(): a new reading anchors at it."""
        self._last_pose = np.asarray(pose, np.float64).reshape(3).copy()
        if self._odom_guess is not None and self._pred_guess is not None:
            self._miss_odom.append(self._miss(self._odom_guess, self._last_pose))
            self._miss_pred.append(self._miss(self._pred_guess, self._last_pose))
        if self._pending_anchor is not None:
            self._anchor_odom = self._pending_anchor
            self._anchor_pose = np.asarray(pose, np.float64).reshape(3).copy()
            self._anchor_stamp = stamp
            self._scans_since_anchor = 0
            self._pending_anchor = None
