"""The "search and rescue" mission (thesis §3.4.3.3, the Mission Controller) as a phase machine.

    Idle --flight reports a pose on the ground--> TakingOff        (command takeoff; home = that position)
    TakingOff --flight Hovering--> Exploring                        (command navigate: flight follows nav)
    Exploring --nav done / failed, or time_limit--> Returning       (command goto home)
    Returning --flight DestinationReached for that goto--> Landing  (command land)
    Returning --no progress along the path for return_replan_time--> Returning (goto the newest path home)
    Returning --return_timeout, or no progress and no path home for return_stuck_time--> Landing
    Landing --flight Landed--> Landed (finished)
    TakingOff --takeoff_timeout--> Landing

The way home is the navigation's `return_path` (waypoints, world m): an A* path on the known map, replanned
from the vehicle every 2 s with the clearance relaxed step by step when the full one finds none; without one,
a straight goto home. Progress home is measured along the path being flown (path_remaining), not as the
straight-line distance to home: the way home may first lead away from it. With no progress for
return_replan_time the mission flies the navigation's newest path from where the vehicle is (a new goto);
it gives up (lands where it is, saying where and why) only after return_stuck_time without progress, or
at return_timeout. `reason` says why exploring ended and anything that went wrong after it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

from quadscout.common import protocol as fi
from quadscout.common.protocol import MissionOrder
from quadscout.services.mission.params import MissionParams

# The phases are the contract's (mission/status carries them); LANDING/LANDED name the mission's phases here.
IDLE, TAKING_OFF, EXPLORING, RETURNING = fi.IDLE, fi.TAKING_OFF, fi.EXPLORING, fi.RETURNING
LANDING, LANDED, PHASES = fi.PHASE_LANDING, fi.PHASE_LANDED, fi.PHASES


def _get(obj: Any, name: str, default: Any = None) -> Any:
    """Field of a dataclass-like object or a dict (a decoded message)."""
    if obj is None:
        return default
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


def nav_finished(nav_status: Any) -> bool:
    """A navigation status has ended: `done` true, or `state` one of done / finished / failed."""
    if nav_status is None:
        return False
    return bool(_get(nav_status, "done", False)) or _get(nav_status, "state") in (
        "done",
        "finished",
        "failed",
    )


def path_remaining(path: tuple[tuple[float, float], ...], xy: tuple[float, float], index: int = 0,
                   window: int = 3) -> tuple[float, int]:
    """How far (m) the vehicle at `xy` still has to fly along the polyline `path` (world m), and the index of
    the segment it is on: its distance to the nearest point of that segment plus the path from there to the
    end. Only segments index … index + window - 1 are candidates, so a path that comes back past an earlier
    point cannot make the vehicle skip ahead; a single point is the straight-line distance to it."""
    if len(path) < 2:
        return (math.dist(xy, path[0]) if path else 0.0), 0
    seg = [math.dist(path[i], path[i + 1]) for i in range(len(path) - 1)]
    index = min(max(index, 0), len(seg) - 1)
    best = (math.inf, math.inf, index)  # (distance to the segment, path left, segment)
    for i in range(index, min(index + window, len(seg))):
        (ax, ay), (bx, by) = path[i], path[i + 1]
        L2 = seg[i] ** 2
        u = 0.0 if L2 == 0.0 else min(max(((xy[0] - ax) * (bx - ax) + (xy[1] - ay) * (by - ay)) / L2, 0.0), 1.0)
        px, py = ax + u * (bx - ax), ay + u * (by - ay)
        off = math.dist(xy, (px, py))
        if off < best[0] - 1e-9:  # the nearest segment; on a tie the earlier one
            best = (off, off + (1.0 - u) * seg[i] + sum(seg[i + 1:]), i)
    return best[1], best[2]


class _Inputs(NamedTuple):
    """What one step of the mission sees: sim time (s), time since the first step (s), the latest nav/status
    and flight/status, and what is read off the latter."""

    stamp: float
    elapsed: float
    nav: Any
    flight: Any
    lost: bool  # flight/status older than flight_status_timeout (or none yet)
    fstate: str | None
    fpos: Any
    accepted: bool  # flight has taken the last command issued


@dataclass(frozen=True)
class MissionState:
    """mission/status."""

    stamp: float
    phase: str
    elapsed: float  # s since the mission started
    finished: bool  # landed after the mission, or ended (mission/status `ended`)
    success: bool  # finished, navigation done (not failed), home reached and landed, nothing went wrong
    reason: str  # why exploring ended (and what happened after), "" while exploring
    home: tuple[float, float] | None  # world, m
    command_seq: int  # seq of the last command issued
    flight_lost: bool  # flight/status older than flight_status_timeout
    phase_started: float = 0.0  # sim time (s) the phase began


class Mission:
    """step(stamp, nav_status, flight_status) -> (MissionOrder or None, MissionState)."""

    def __init__(self, params: MissionParams | None = None) -> None:
        self.p = params or MissionParams()
        self.phase = IDLE
        self.reason = ""
        self.home: tuple[float, float] | None = None
        self._t0: float | None = None
        self._phase_t = 0.0
        self._seq = 0
        self._cmd: MissionOrder | None = None
        self._sent_t = -math.inf
        self._new = False
        self._flight_t: float | None = None
        self._path: tuple[tuple[float, float], ...] = ()  # the path home being flown, from where it began
        self._path_index = 0
        self._best_left = math.inf  # least path left (m) so far on the way home
        self._best_left_t = 0.0  # when it last got shorter by return_stuck_distance
        self._replan_t = 0.0
        self._replans = 0
        self._clean = True  # nothing went wrong (timeouts, blocked return, unexpected landing)

    def resume(self, status: Any, command: MissionOrder | None) -> None:
        """Go on from an earlier run's last mission/status and mission/command (the service was restarted):
        the phase, when it began, home, the reason so far, the mission clock and the command in force (repeated
        with its own seq, so flight takes it as a repeat). `status` has stamp, phase, reason, elapsed, home
        ((x, y) m or None) and phase_started (s), as mission/status carries them."""
        phase = _get(status, "phase")
        if phase not in PHASES:
            raise ValueError(f"phase: {phase!r} is not a mission phase {PHASES}")
        stamp = float(_get(status, "stamp", 0.0))
        self.phase = phase
        self.reason = _get(status, "reason", "") or ""
        home = _get(status, "home")
        self.home = None if home is None else (float(home[0]), float(home[1]))
        self._t0 = stamp - float(_get(status, "elapsed", 0.0))
        self._phase_t = float(_get(status, "phase_started", stamp))
        self._clean = "; " not in self.reason  # every problem after the end-of-exploring reason is added with "; "
        if command is not None:
            self._seq, self._cmd, self._new = int(command.seq), command, False
        self._sent_t = -math.inf  # the command in force goes out again at the first step
        # the return's progress is measured afresh, along the path of the goto in force
        if command is not None and command.kind == "goto" and command.waypoints:
            self._path = tuple((float(x), float(y)) for x, y in command.waypoints)
        self._path_index = 0
        self._best_left, self._best_left_t = math.inf, stamp
        self._replan_t = stamp

    def _issue(self, stamp: float, kind: str, **kw: Any) -> None:
        self._seq += 1
        self._cmd = MissionOrder(kind, self._seq, **kw)
        self._new = True

    def _enter(self, stamp: float, phase: str) -> None:
        self.phase, self._phase_t = phase, stamp

    def _add_reason(self, text: str) -> None:
        if self.reason:
            self._clean = False  # anything after the end-of-exploring reason is a problem
        self.reason = f"{self.reason}; {text}" if self.reason else text

    def _home_path(self, nav_status: Any) -> tuple[tuple[float, float], ...]:
        """The navigation's return_path, ending at home."""
        path = _get(nav_status, "return_path") or ()
        path = tuple((float(x), float(y)) for x, y in path)
        if self.home is not None and (not path or math.dist(path[-1], self.home) > 1e-6):
            path = path + (self.home,)
        return path

    def _fly_home(self, stamp: float, path: tuple[tuple[float, float], ...], fpos: Any) -> None:
        """goto along `path`; progress is measured along it from where the vehicle is now."""
        self._issue(stamp, "goto", waypoints=path)
        here = None if fpos is None else (float(fpos[0]), float(fpos[1]))
        self._path = ((here,) if here is not None else ()) + path
        self._path_index = 0
        self._best_left = path_remaining(self._path, here)[0] if here is not None else math.inf
        self._replan_t = stamp

    def _start_return(self, stamp: float, why: str, nav_status: Any, fpos: Any = None) -> None:
        self._add_reason(why)
        path = self._home_path(nav_status)
        if not path:
            self._land(stamp, "no home position: landing here")
            return
        self._fly_home(stamp, path, fpos)
        self._best_left_t = stamp
        self._enter(stamp, RETURNING)

    def _land(self, stamp: float, why: str | None = None) -> None:
        if why:
            self._add_reason(why)
        self._issue(stamp, "land")
        self._enter(stamp, LANDING)

    def step(
        self, stamp: float, nav_status: Any, flight_status: Any
    ) -> tuple[MissionOrder | None, MissionState]:
        """Advance to sim time stamp (s). nav_status: nav/status (object or dict with `done`/`state`,
        `reason`, optional `return_path`); flight_status: flight/status (ControllerStatus or dict). Either may be
        None (not received yet). Returns the command to publish on mission/command (new, or the current one
        repeated every resend_period; None otherwise) and the status."""
        p = self.p
        if self._t0 is None:
            self._t0 = stamp
        if flight_status is not None:
            self._flight_t = float(_get(flight_status, "stamp", stamp))
        fseq = _get(flight_status, "mission_seq")
        now = _Inputs(
            stamp=stamp,
            elapsed=stamp - self._t0,
            nav=nav_status,
            flight=flight_status,
            lost=self._flight_t is None or stamp - self._flight_t > p.flight_status_timeout,
            fstate=_get(flight_status, "state"),
            fpos=_get(flight_status, "position"),
            # Without a mission_seq field (an older flight/status) acceptance cannot be checked: assume it.
            accepted=fseq is None or int(fseq) >= self._seq,
        )
        phase_step = {IDLE: self._idle, TAKING_OFF: self._taking_off, EXPLORING: self._exploring,
                      RETURNING: self._returning, LANDING: self._landing}.get(self.phase)
        if phase_step is not None:
            phase_step(now)

        cmd = None
        if (
            self._cmd is not None
            and self.phase != LANDED
            and (self._new or stamp - self._sent_t >= p.resend_period)
        ):
            cmd, self._sent_t, self._new = self._cmd, stamp, False
        status = MissionState(
            stamp=stamp,
            phase=self.phase,
            elapsed=now.elapsed,
            finished=self.phase == LANDED,
            success=self.phase == LANDED and self._clean and self.reason.startswith("navigation done"),
            reason=self.reason,
            home=self.home,
            command_seq=self._seq,
            flight_lost=now.lost,
            phase_started=self._phase_t,
        )
        return cmd, status

    # --- one method per phase: what moves the mission on from it ------------------------------------------
    def _idle(self, now: _Inputs) -> None:
        p = self.p
        if not now.lost and not _get(now.flight, "pose_stale", False) and (
            now.fpos is not None or now.fstate is not None
        ):
            # Home is where it takes off; a flight/status without a position leaves it unknown (then the
            # return needs the navigation's return_path, or it lands where it is).
            self.home = None if now.fpos is None else (float(now.fpos[0]), float(now.fpos[1]))
            self._issue(now.stamp, "takeoff", altitude=p.operating_altitude)
            self._enter(now.stamp, TAKING_OFF)
        elif now.elapsed > p.time_limit:
            self.reason = "time limit before takeoff (no flight status with a pose)"
            self._enter(now.stamp, LANDED)

    def _taking_off(self, now: _Inputs) -> None:
        p = self.p
        if now.accepted and now.fstate == fi.HOVERING:
            self._issue(now.stamp, "navigate")
            self._enter(now.stamp, EXPLORING)
        elif now.stamp - self._phase_t > p.takeoff_timeout:
            self._land(now.stamp, f"takeoff timeout ({p.takeoff_timeout:.0f} s)")
        elif now.elapsed > p.time_limit:
            self._land(now.stamp, "time limit")

    def _exploring(self, now: _Inputs) -> None:
        p = self.p
        if now.fstate in (fi.LANDED, fi.GROUND_AT_REST) and not now.lost:
            self._add_reason(f"flight on the ground unexpectedly ({now.fstate})")
            self._enter(now.stamp, LANDED)
        elif nav_finished(now.nav):
            nav_reason = _get(now.nav, "reason", "") or ""
            failed = bool(_get(now.nav, "failed", False)) or _get(now.nav, "state") == "failed"
            word = "navigation failed" if failed else "navigation done"
            self._start_return(now.stamp, f"{word}: {nav_reason}" if nav_reason else word, now.nav, now.fpos)
        elif now.elapsed > p.time_limit:
            self._start_return(now.stamp, f"time limit ({p.time_limit:.0f} s)", now.nav, now.fpos)

    def _returning(self, now: _Inputs) -> None:
        p = self.p
        here = None if now.fpos is None else (float(now.fpos[0]), float(now.fpos[1]))
        left = math.inf
        if here is not None and self._path:
            left, self._path_index = path_remaining(self._path, here, self._path_index)
            if left < self._best_left - p.return_stuck_distance:
                self._best_left, self._best_left_t = left, now.stamp
        stalled = now.stamp - self._best_left_t
        if now.accepted and now.fstate == fi.HOVERING and _get(now.flight, "outcome") == fi.DESTINATION_REACHED:
            self._land(now.stamp)
        elif now.stamp - self._phase_t > p.return_timeout:
            self._land(now.stamp, f"return timeout ({p.return_timeout:.0f} s): landing where it is"
                       + self._where(here, left))
        elif stalled > p.return_replan_time and now.stamp - self._replan_t > p.return_replan_time:
            # blocked on this path: fly the navigation's newest one, planned from here on the current map
            # (with the clearance relaxed as far as the vehicle's safety radius where the full one finds none)
            nav_path = tuple(_get(now.nav, "return_path") or ())
            if nav_path:
                self._replans += 1
                self._fly_home(now.stamp, self._home_path(now.nav), now.fpos)
            elif stalled > p.return_stuck_time:
                self._land(now.stamp, "return blocked: no path home in the known map: landing here"
                           + self._where(here, left))
        elif stalled > p.return_stuck_time and not _get(now.nav, "return_path"):
            # never while navigation knows a path home: then it re-plans (above) until return_timeout
            self._land(now.stamp, f"return blocked (no progress along the path home in {p.return_stuck_time:.0f} s,"
                       f" {self._replans} re-plans, no path home now): landing here" + self._where(here, left))

    def _where(self, here: tuple[float, float] | None, left: float) -> str:
        """' at (x, y), D m from home, L m of path left' for a reason."""
        if here is None:
            return ""
        text = f" at ({here[0]:.1f}, {here[1]:.1f})"
        if self.home is not None:
            text += f", {math.dist(here, self.home):.1f} m from home"
        if math.isfinite(left):
            text += f", {left:.1f} m of path left"
        return text

    def _landing(self, now: _Inputs) -> None:
        p = self.p
        if now.accepted and now.fstate == fi.LANDED:
            self._enter(now.stamp, LANDED)
        elif now.stamp - self._phase_t > p.land_timeout and "land timeout" not in self.reason:
            self._add_reason(f"land timeout ({p.land_timeout:.0f} s)")
