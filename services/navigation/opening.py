"""Opening detection with potential-field obstacle avoidance: the thesis's "exploration algorithm" (§3.4.3.2).

Opening detection. Over the scan, the ratio of consecutive ranges marks an opening: the edge of a wall or
obstacle with free space (or a much farther wall) behind it.

    r_corner = max_i  r_i / r_{i+1}                                           (3.45)

We take the ratio both ways (max(r_i/r_{i+1}, r_{i+1}/r_i)) so openings on either side of an edge count,
and the corner is the nearer of the two beams. Its position, with the vehicle's estimated pose (x, y, ψ)
and the beam angle θ in the body frame:

    x_corner = x_UAV + r_corner cos(ψ + θ)                                    (3.46)
    y_corner = y_UAV + r_corner sin(ψ + θ)                                    (3.47)

The target: at the mean of the ranges on the two sides of the corner, in the direction 10° past the corner
into the opening (thesis). Ours: that distance is capped (max_target_distance) and kept target_clearance
short of the range measured in the target's direction, so the target is in seen free space.

The vehicle faces the target and flies at

    v_forward = K0 + Kp ∛l          (l = distance to the target)               (3.48)

plus the avoidance velocity, summed over the beams, each pointing away from its return:

    v_i = K / r_i · r̂_i           (r̂_i = −(cos θ_i, sin θ_i))                  (3.49)

Ours: only beams shorter than avoid_distance contribute (far walls would push too) and the sum is capped.

Ending (the thesis does not say when it stops; it reports the method fails on its map 2): done when there is
no opening (ours: after turning round once to look behind, the scan being 270°), or when revisit_limit
targets in a row fall near earlier targets (nothing new), or after
max_targets; failed when it has not moved stuck_distance in stuck_window (stuck) or at time_limit. It never
crashes: the avoidance and the flight controller's stopping-distance limit keep it off the walls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quadscout.common.geometry import wrap_angle
from quadscout.common.protocol import VelocityRequest
from quadscout.services.navigation.params import OpeningParams, WallParams


def clean_ranges(ranges: np.ndarray, range_min: float = 0.0, range_max: float = 30.0) -> np.ndarray:
    """Ranges (m) with no-returns (inf, NaN, > range_max) set to range_max and short returns to range_min."""
    r = np.asarray(ranges, dtype=float).copy()
    r[~np.isfinite(r) | (r > range_max)] = range_max
    return np.maximum(r, max(range_min, 1e-3))


def avoidance_velocity(
    ranges: np.ndarray,
    angles: np.ndarray,
    k: float,
    influence: float,
    max_speed: float,
    range_min: float = 0.0,
) -> tuple[float, float]:
    """eq. 3.49 summed over the beams: body-frame (vx, vy), m/s, away from returns shorter than influence."""
    r = np.asarray(ranges, dtype=float)
    a = np.asarray(angles, dtype=float)
    near = np.isfinite(r) & (r >= range_min) & (r < influence)
    if not np.any(near) or k <= 0.0:
        return 0.0, 0.0
    r, a = np.maximum(r[near], 1e-3), a[near]
    vx = float(np.sum(-k / r * np.cos(a)))
    vy = float(np.sum(-k / r * np.sin(a)))
    n = math.hypot(vx, vy)
    if n > max_speed > 0.0:
        vx, vy = vx * max_speed / n, vy * max_speed / n
    return vx, vy


@dataclass
class Opening:
    """A detected opening: the corner (eqs. 3.45-3.47) and the target chosen for it. World frame, m, rad."""

    ratio: float
    corner_index: int
    corner_range: float
    corner_angle: float  # body frame
    corner: tuple[float, float]
    target_range: float
    target_angle: float  # body frame
    target: tuple[float, float]


def detect_openings(
    ranges: np.ndarray,
    angles: np.ndarray,
    pose: tuple[float, float, float],
    params: OpeningParams,
    range_min: float = 0.0,
    range_max: float = 30.0,
) -> list[Opening]:
    """All openings with ratio >= min_ratio, largest ratio first. pose = (x, y, yaw) in the world frame."""
    x, y, yaw = pose
    a = np.asarray(angles, dtype=float)
    r = clean_ranges(ranges, range_min, range_max)
    if r.size < 2:
        return []
    ratio = np.maximum(r[:-1] / r[1:], r[1:] / r[:-1])
    order = np.argsort(-ratio, kind="stable")
    off = math.radians(params.target_angle_offset)
    out: list[Opening] = []
    for i in order:
        if ratio[i] < params.min_ratio:
            break
        c, f = (i, i + 1) if r[i] < r[i + 1] else (i + 1, i)  # corner = nearer beam, f = far side
        rc, th = float(r[c]), float(a[c])
        corner = (x + rc * math.cos(yaw + th), y + rc * math.sin(yaw + th))  # (3.46), (3.47)
        side = 1.0 if a[f] > a[c] else -1.0
        th_t = th + side * off
        j = int(np.argmin(np.abs(a - th_t)))
        d_t = min(0.5 * (r[c] + r[f]), params.max_target_distance, float(r[j]) - params.target_clearance)
        if d_t <= 0.0:
            continue
        target = (x + d_t * math.cos(yaw + th_t), y + d_t * math.sin(yaw + th_t))
        out.append(Opening(float(ratio[i]), c, rc, th, corner, d_t, th_t, target))
    return out


def forward_speed(distance: float, params: OpeningParams) -> float:
    """eq. 3.48: v = K0 + Kp ∛l (m/s), capped at max_forward_speed."""
    return min(
        params.k0 + params.kp * math.copysign(abs(distance) ** (1.0 / 3.0), distance),
        params.max_forward_speed,
    )


class ProgressMonitor:
    """Stuck detection: moved less than `distance` (m) over the last `window` (s)."""

    def __init__(self, window: float, distance: float) -> None:
        self.window, self.distance = window, distance
        self._anchor: tuple[float, float, float] | None = None

    def update(self, stamp: float, x: float, y: float) -> bool:
        """True when stuck. The anchor moves on whenever the vehicle gets `distance` away from it."""
        if self._anchor is None or math.hypot(x - self._anchor[1], y - self._anchor[2]) >= self.distance:
            self._anchor = (stamp, x, y)
            return False
        return stamp - self._anchor[0] >= self.window


@dataclass
class ReactiveStatus:
    """nav/status of the reactive algorithms. done: it has ended (see reason); failed: it did not succeed."""

    state: str
    done: bool = False
    failed: bool = False
    reason: str = ""
    counts: dict = field(default_factory=dict)
    target: tuple[float, float] | None = None


class ReactiveNavigator:
    """What the reactive navigators (opening, wall) share: the ending (done or failed, with a reason), the
    mission clock from the first step, the time limit and stuck detection. Drive with step(); it returns the
    velocity request for the flight controller (None once ended). A subclass writes `_advance` (one step of
    a run that has begun), `_counts` and `_target_point` (for status); `first_state` is its state at the
    first step."""

    first_state = "exploring"

    def __init__(self, params: OpeningParams | WallParams) -> None:
        self.p = params
        self.state = "idle"
        self.reason = ""
        self.failed = False
        self._t0: float | None = None  # sim time of the first step, s
        self._monitor = ProgressMonitor(params.stuck_window, params.stuck_distance)

    def _end(self, reason: str, failed: bool) -> None:
        self.state, self.reason, self.failed = ("failed" if failed else "done"), reason, failed

    def step(
        self,
        stamp: float,
        pose: tuple[float, float, float],
        ranges: np.ndarray,
        angles: np.ndarray,
        range_min: float = 0.0,
        range_max: float = 30.0,
    ) -> tuple[VelocityRequest | None, ReactiveStatus]:
        """One control step at sim time stamp (s). pose = (x, y, yaw) world; scan in the body frame."""
        if self.state in ("done", "failed"):
            return None, self.status()
        if self._t0 is None:
            self._t0 = stamp
            self.state = self.first_state
        return self._advance(stamp, pose, ranges, angles, range_min, range_max)

    def _advance(
        self,
        stamp: float,
        pose: tuple[float, float, float],
        ranges: np.ndarray,
        angles: np.ndarray,
        range_min: float,
        range_max: float,
    ) -> tuple[VelocityRequest | None, ReactiveStatus]:
        raise NotImplementedError

    def status(self) -> ReactiveStatus:
        return ReactiveStatus(
            state=self.state,
            done=self.state in ("done", "failed"),
            failed=self.failed,
            reason=self.reason,
            counts=self._counts(),
            target=self._target_point(),
        )

    def _counts(self) -> dict:
        """The navigator's own counters for nav/status."""
        raise NotImplementedError

    def _target_point(self) -> tuple[float, float] | None:
        """The point (m, world) nav/status shows as its target."""
        raise NotImplementedError

    def _timed_out_or_stuck(self, stamp: float, x: float, y: float) -> bool:
        """End the run (failed) when past the time limit or stuck at (x, y) (m, world); True when it ended."""
        p = self.p
        if stamp - self._t0 > p.time_limit:
            self._end(f"time limit {p.time_limit:.0f} s", failed=True)
            return True
        if self._monitor.update(stamp, x, y):
            self._end(f"stuck: moved < {p.stuck_distance} m in {p.stuck_window:.0f} s", failed=True)
            return True
        return False


class OpeningExplorer(ReactiveNavigator):
    """The opening explorer (thesis §3.4.3.2): fly to an opening detected in the scan, turning round once to see
    behind before concluding there is none."""

    def __init__(self, params: OpeningParams | None = None) -> None:
        super().__init__(params or OpeningParams())
        self.target: Opening | None = None
        self.targets: list[tuple[float, float]] = []  # every target chosen (for the ending rule only)
        self._chosen_at = -math.inf
        self._revisits = 0
        self._reached = 0
        self._look_heading: float | None = None

    def _select(self, stamp: float, pose: tuple[float, float, float], ranges, angles, rmin, rmax) -> bool:
        p = self.p
        openings = detect_openings(ranges, angles, pose, p, rmin, rmax)
        if not openings:
            if self._look_heading is None:
                # Ours: the scan covers 270°; turn round once to see behind before concluding.
                self._look_heading = float(wrap_angle(pose[2] + math.pi))
                self.state = "looking"
                return False
            self._end("no opening in the scan, behind either", failed=False)
            return False
        self._look_heading = None
        self.state = "exploring"
        recent = self.targets[-p.recent_targets :] if p.recent_targets > 0 else []
        pick = next(
            (o for o in openings if all(math.dist(o.target, t) > p.visited_radius for t in recent)),
            openings[0],
        )
        if any(math.dist(pick.target, t) <= p.visited_radius for t in self.targets):
            self._revisits += 1
        else:
            self._revisits = 0
        self.target, self._chosen_at = pick, stamp
        self.targets.append(pick.target)
        if self._revisits >= p.revisit_limit:
            self._end(f"{self._revisits} targets in a row near earlier ones: nothing new", failed=False)
            return False
        if len(self.targets) > p.max_targets:
            self._end(f"max_targets ({p.max_targets}) reached", failed=False)
            return False
        return True

    def _advance(self, stamp, pose, ranges, angles, range_min, range_max):
        p = self.p
        x, y, yaw = pose
        if self._timed_out_or_stuck(stamp, x, y):
            return None, self.status()
        if self.state == "looking":
            if abs(float(wrap_angle(self._look_heading - yaw))) > 0.1:
                self._monitor.update(stamp, x, y + p.stuck_distance * 2)  # turning on the spot is not stuck
                return self._look(), self.status()
            self.target = None
        need = self.target is None or stamp - self._chosen_at >= p.replan_period
        if self.target is not None and math.dist((x, y), self.target.target) < p.target_tolerance:
            self._reached += 1
            need = True
        if need and not self._select(stamp, pose, ranges, angles, range_min, range_max):
            if self.state == "looking":
                return self._look(), self.status()
            return None, self.status()
        tx, ty = self.target.target
        dist = math.hypot(tx - x, ty - y)
        bearing = math.atan2(ty - y, tx - x)
        b = float(wrap_angle(bearing - yaw))
        v = forward_speed(dist, p)
        # Fly forward only when roughly facing the target; turn first otherwise (the UAV faces the target).
        v *= max(0.0, math.cos(b)) ** 2
        ax, ay = avoidance_velocity(ranges, angles, p.k_avoid, p.avoid_distance, p.max_avoid_speed, range_min)
        req = VelocityRequest(
            vx=v * math.cos(b) + ax,
            vy=v * math.sin(b) + ay,
            frame="body",
            heading=bearing,
            altitude=p.altitude,
        )
        return req, self.status()

    def _look(self) -> VelocityRequest:
        return VelocityRequest(0.0, 0.0, heading=self._look_heading, altitude=self.p.altitude)

    def _counts(self) -> dict:
        return {"targets": len(self.targets), "reached": self._reached, "revisits": self._revisits}

    def _target_point(self) -> tuple[float, float] | None:
        return self.target.target if self.target else None
