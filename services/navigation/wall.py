"""Left-wall following (thesis §3.4.3.1, Table 3.1, Algorithm 1, eq. 3.44).

Ranges (body frame, angles CCW from forward, the LIDAR at the body origin):
  Range1 at 90° + 10° (the left normal, 10° behind), Range2 at 90° − 10° (10° ahead), Range3 at 0°.
The thesis says "Range1 and Range2 denote the ranges at 10° to the left"; we place them 10° either side of
the left normal because then eq. 3.44

    v_yaw = K_yaw (Range2 − Range1)                                          (3.44)

is zero when flying parallel to the wall and turns away from a wall that converges (Range2 < Range1 →
clockwise), towards one that diverges. Each Range is the median of the valid beams within ±1° (noise).

Decision table (Table 3.1), Left = a wall within left_detect_distance on the left, and the column that
decides the clockwise turn read as Range3 < front_threshold (1.5 m), as Algorithm 1 and the text say (the
table is copied from a maze robot [12]; a literal "Right" column would turn into the right wall):

    Left  Front  Action
    0     X      turn counter-clockwise (the wall ended: go round its end)
    1     0      go straight: forward speed, yaw by eq. 3.44
    1     1      turn clockwise: stop and turn 90° right (Algorithm 1), then follow again

Where the table and Algorithm 1 disagree (Left 0, Front 1: the table's "0 X" would arc counter-clockwise into
the wall ahead) we follow Algorithm 1: a wall ahead always means turn 90° right, after which that wall is on
the left. An arc counter-clockwise that has turned a full circle without finding a wall (open space) goes
back to seeking: straight ahead until a wall.

Ours: "translation velocity = forward velocity + avoidance velocity": a sideways velocity holds
wall_distance to the left wall (k_distance), plus eq. 3.49's avoidance from returns nearer than
avoid_distance. Before the first wall it flies straight ahead (seeking) until a wall is ahead or on the left.

Ending (the thesis does not say): from the moment it first follows a wall it drops a trail point every
trail_spacing (0.5 m). The lap is complete when it is back at a point of its own trail — within lap_radius,
heading within 45° — after travelling at least lap_min_distance and turning (net, signed) at least
lap_min_heading_change since that point, turning clockwise: with the wall on the left, a room's boundary is
gone round clockwise. Normally that point is where it started following; if it left that wall (a 90° turn at a
wall ahead can hop from an obstacle to the outer wall) the lap is the first cycle it repeats. A
counter-clockwise lap is round an obstacle (an island, the thesis's known failure): ours, it turns towards
the open direction (room for the vehicle) whose far end is farthest from every trail so far, flies straight
until a wall is ahead and follows that one, at most max_islands times. Failed: stuck (moved < stuck_distance in stuck_window)
or time_limit.
"""

from __future__ import annotations

import math

import numpy as np

from quadscout.common.geometry import wrap_angle
from quadscout.common.protocol import VelocityRequest
from quadscout.services.navigation.opening import ReactiveNavigator, avoidance_velocity
from quadscout.services.navigation.params import WallParams

TURN_CCW = "turn_counter_clockwise"
GO_STRAIGHT = "go_straight"
TURN_CW = "turn_clockwise"


def decide(left_wall: bool, front_wall: bool) -> str:
    """Table 3.1 (its clockwise-turn column read as the front), a wall ahead first as in Algorithm 1."""
    if front_wall:
        return TURN_CW
    return GO_STRAIGHT if left_wall else TURN_CCW


def range_at(
    ranges: np.ndarray,
    angles: np.ndarray,
    angle: float,
    half_width: float,
    range_min: float = 0.0,
    range_max: float = 30.0,
) -> float:
    """Median valid range (m) within ±half_width (rad) of `angle`; range_max when no beam returned."""
    a = np.asarray(angles, dtype=float)
    r = np.asarray(ranges, dtype=float)
    sel = np.abs(wrap_angle(a - angle)) <= max(half_width, 1e-9)
    if not np.any(sel):
        sel = np.zeros(a.shape, dtype=bool)
        sel[int(np.argmin(np.abs(wrap_angle(a - angle))))] = True
    v = r[sel]
    v = v[np.isfinite(v) & (v >= range_min) & (v <= range_max)]
    return float(np.median(v)) if v.size else float(range_max)


def wall_ranges(
    ranges, angles, params: WallParams, range_min=0.0, range_max=30.0
) -> tuple[float, float, float]:
    """(Range1, Range2, Range3) in m."""
    hw = math.radians(params.beam_half_width)
    off = math.radians(params.side_beam_offset)
    r1 = range_at(ranges, angles, math.pi / 2 + off, hw, range_min, range_max)
    r2 = range_at(ranges, angles, math.pi / 2 - off, hw, range_min, range_max)
    r3 = range_at(ranges, angles, 0.0, hw, range_min, range_max)
    return r1, r2, r3


def left_wall_distance(r1: float, r2: float, offset: float) -> float:
    """Perpendicular distance (m) from the vehicle to the line through the Range1 and Range2 returns."""
    p1 = np.array([r1 * math.cos(math.pi / 2 + offset), r1 * math.sin(math.pi / 2 + offset)])
    p2 = np.array([r2 * math.cos(math.pi / 2 - offset), r2 * math.sin(math.pi / 2 - offset)])
    chord = float(np.linalg.norm(p2 - p1))
    if chord < 1e-9:
        return float(min(r1, r2))
    return abs(float(p1[0] * p2[1] - p1[1] * p2[0])) / chord


class WallFollower(ReactiveNavigator):
    """The wall follower (thesis §3.4.3.1): seek a wall, keep it on the left, and end on a clockwise lap of the
    room. States: idle, seeking, following, turning, done, failed."""

    first_state = "seeking"

    def __init__(self, params: WallParams | None = None) -> None:
        super().__init__(params or WallParams())
        self.action = ""
        self.lap_start: tuple[float, float] | None = None  # the trail point the completed lap came back to
        self.travelled = 0.0  # m along the trail (since it first followed a wall, or since the last escape)
        self.heading_change = 0.0  # rad, net signed, along the trail
        self.heading_change_total = 0.0  # rad, net signed, since the start (for the open-space arc rule)
        self.turns = 0
        self.islands = 0  # counter-clockwise laps (round an obstacle) left so far
        self._trail: list[tuple[float, float, float, float, float]] = []  # x, y, yaw, travelled, heading
        self._old_trail: list[tuple[float, float]] = []  # trails of the islands left so far
        self._escaping = False
        self._turn_heading = 0.0
        self._after_turn = "following"
        self._arc_start: float | None = None
        self._last: tuple[float, float, float] | None = None

    def _odometry(self, x: float, y: float, yaw: float, on_trail: bool = True) -> None:
        """Integrate distance and net heading; drop a trail point every trail_spacing metres."""
        if self._last is not None:
            dyaw = float(wrap_angle(yaw - self._last[2]))
            self.heading_change_total += dyaw
            if on_trail:
                self.travelled += math.hypot(x - self._last[0], y - self._last[1])
                self.heading_change += dyaw
        self._last = (x, y, yaw)
        if on_trail and (not self._trail or self.travelled - self._trail[-1][3] >= self.p.trail_spacing):
            self._trail.append((x, y, yaw, self.travelled, self.heading_change))

    def _escape_heading(self, pose, ranges, angles, range_min: float, range_max: float) -> float:
        """World heading to leave an island by: the beam whose end is farthest from every trail so far.

        Only beams with room for the vehicle (the beams within ±escape_half_width all at least
        escape_min_range) count; none: turn 90° right, away from the wall on the left.
        """
        p = self.p
        x, y, yaw = pose
        r = np.asarray(ranges, dtype=float).copy()
        a = np.asarray(angles, dtype=float)
        r[~np.isfinite(r) | (r > range_max)] = range_max
        r[r < range_min] = 0.0
        step = float(np.median(np.abs(np.diff(a)))) if a.size > 1 else 1.0
        k = max(1, int(round(math.radians(p.escape_half_width) / max(step, 1e-6))))
        # the smallest range within ±k beams: the room a vehicle has along each direction
        pad = np.pad(r, k, constant_values=0.0)
        room = np.min(np.lib.stride_tricks.sliding_window_view(pad, 2 * k + 1), axis=1)
        ok = room >= p.escape_min_range
        if not np.any(ok) or not self._old_trail:
            return float(wrap_angle(yaw - math.pi / 2))
        d = np.minimum(room, 10.0) - 1.0
        ex, ey = x + d * np.cos(yaw + a), y + d * np.sin(yaw + a)
        tr = np.asarray(self._old_trail)[:: max(1, len(self._old_trail) // 400)]
        dist = np.min(np.hypot(ex[:, None] - tr[None, :, 0], ey[:, None] - tr[None, :, 1]), axis=1)
        dist[~ok] = -1.0
        return float(wrap_angle(yaw + a[int(np.argmax(dist))]))

    def _reset_trail(self) -> None:
        self._trail, self.travelled, self.heading_change = [], 0.0, 0.0

    def lap_closed(self, x: float, y: float, yaw: float) -> tuple[int, float] | None:
        """(index of the trail point, net turn in rad) if the vehicle is back on its own trail after a lap."""
        p = self.p
        if not self._trail:
            return None
        tr = np.asarray(self._trail)
        ok = (
            (self.travelled - tr[:, 3] >= p.lap_min_distance)
            & (np.hypot(tr[:, 0] - x, tr[:, 1] - y) <= p.lap_radius)
            & (np.abs(wrap_angle(tr[:, 2] - yaw)) < math.radians(45.0))
            & (np.abs(self.heading_change - tr[:, 4]) >= math.radians(p.lap_min_heading_change))
        )
        idx = np.nonzero(ok)[0]
        if idx.size == 0:
            return None
        i = int(idx[0])
        return i, float(self.heading_change - tr[i, 4])

    def lap_complete(self, x: float, y: float, yaw: float | None = None) -> bool:
        """Back on the trail after a clockwise lap (room boundary: wall on the left, turning right)."""
        hit = self.lap_closed(x, y, self._last[2] if yaw is None and self._last else (yaw or 0.0))
        return hit is not None and hit[1] < 0.0

    def _advance(self, stamp, pose, ranges, angles, range_min, range_max):
        p = self.p
        x, y, yaw = pose
        trail = self.state in ("following", "turning") and self._after_turn != "seeking"
        self._odometry(x, y, yaw, on_trail=trail)
        hit = self.lap_closed(x, y, yaw)
        if hit is not None:
            i, net = hit
            self.lap_start = self._trail[i][:2]
            lap_len = self.travelled - self._trail[i][3]
            if net < 0.0:
                self._end(f"lap complete: {lap_len:.1f} m, turned {math.degrees(net):.0f}°", failed=False)
                return None, self.status()
            # Counter-clockwise lap: round an obstacle (an island), not the room. Leave it (ours).
            self.islands += 1
            if self.islands > p.max_islands:
                self._end(f"only islands found ({self.islands} counter-clockwise laps)", failed=False)
                return None, self.status()
            self._old_trail += [(t[0], t[1]) for t in self._trail]
            self._reset_trail()
            self._turn_heading = self._escape_heading(pose, ranges, angles, range_min, range_max)
            self.state, self._after_turn = "turning", "seeking"
            self._escaping = True
        if self._timed_out_or_stuck(stamp, x, y):
            return None, self.status()

        r1, r2, r3 = wall_ranges(ranges, angles, p, range_min, range_max)
        off = math.radians(p.side_beam_offset)
        d_left = left_wall_distance(r1, r2, off)
        left = d_left < p.left_detect_distance
        front = r3 < p.front_threshold
        ax, ay = avoidance_velocity(ranges, angles, p.k_avoid, p.avoid_distance, p.max_side_speed, range_min)

        if self.state == "turning":
            err = float(wrap_angle(self._turn_heading - yaw))
            if abs(err) > p.turn_tolerance:
                return VelocityRequest(ax, ay, heading=self._turn_heading, altitude=p.altitude), self.status()
            self.state, self._after_turn = self._after_turn, "following"
        if self.state == "seeking":
            parallel_left = left and abs(r2 - r1) < p.seek_parallel_tolerance and not self._escaping
            if not front and not parallel_left:
                self.action = GO_STRAIGHT  # a left "wall" that is not a wall along us (e.g. a far corner)
                req = VelocityRequest(p.forward_speed + ax, ay, yaw_rate=0.0, altitude=p.altitude)
                return req, self.status()
            self.state, self._escaping = "following", False

        self.action = decide(left, front)
        if self.action == TURN_CW:
            # Algorithm 1: a wall ahead, turn 90° right (on the spot) and follow it on the left.
            self._turn_heading = float(wrap_angle(yaw - math.pi / 2))
            self.state = "turning"
            self.turns += 1
            return VelocityRequest(ax, ay, heading=self._turn_heading, altitude=p.altitude), self.status()
        if self.action == TURN_CCW:
            # Go round the wall's end: an arc of radius about wall_distance.
            w = min(p.turn_rate, p.lost_wall_speed / p.wall_distance)
            if self._arc_start is None:
                self._arc_start = self.heading_change_total
            if self.heading_change_total - self._arc_start > 2.0 * math.pi:
                self.state, self._arc_start = "seeking", None  # a full circle and no wall: open space
                self._reset_trail()
            return VelocityRequest(p.lost_wall_speed + ax, ay, yaw_rate=w, altitude=p.altitude), self.status()
        self._arc_start = None
        wz = max(-p.turn_rate, min(p.turn_rate, p.k_yaw * (r2 - r1)))  # eq. 3.44
        vy = max(-p.max_side_speed, min(p.max_side_speed, p.k_distance * (d_left - p.wall_distance))) + ay
        return VelocityRequest(p.forward_speed + ax, vy, yaw_rate=wz, altitude=p.altitude), self.status()

    def _counts(self) -> dict:
        return {
            "travelled_m": round(self.travelled, 2),
            "heading_change_deg": round(math.degrees(self.heading_change), 1),
            "turns": self.turns,
            "islands": self.islands,
            "action": self.action,
        }

    def _target_point(self) -> tuple[float, float] | None:
        return self.lap_start  # the trail point the completed lap came back to
