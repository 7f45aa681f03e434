"""Collision events from the physics engine's contact points.

A *contact* is the vehicle touching one named solid ('wall 3', 'box 1', 'cylinder 0', 'floor'). It begins when
the solid first appears among the vehicle's contact points and ends only after `separation_time` without any
contact with it, so a contact that persists (or chatters, bouncing for a few steps) over many physics steps
is one event. Each contact with a wall, box or cylinder is a collision. A contact with the floor is reported
only when the vehicle meets it at `landing_speed` (0.1 m/s) or faster, with its speed: a touch-down or an
impact, which the metrics service tells apart (its safe_landing_speed); resting on the floor (disarmed or
armed) is not reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class CollisionEvent:
    """One collision: sim time (s), the vehicle's position (m, world), the first contact point on the solid
    (m, world), what was hit ('wall 3', 'box 1', 'cylinder 0', 'floor'; indices into the world's tuples) and
    the vehicle's speed just before the contact (m/s)."""

    stamp: float
    position: tuple[float, float, float]
    contact_point: tuple[float, float, float]
    what: str
    speed: float

    @property
    def other(self) -> str:
        """What was hit: the name of the Collision message's field for `what`."""
        return self.what


class ContactTracker:
    """Turns per-step contact sets into one event per contact (see the module docstring)."""

    def __init__(self, separation_time: float, landing_speed: float):
        self.separation_time = separation_time
        self.landing_speed = landing_speed
        self._last_seen: dict[str, float] = {}

    @property
    def in_contact(self) -> bool:
        """True while any contact is open."""
        return bool(self._last_seen)

    @property
    def active(self) -> tuple[str, ...]:
        """Names of the solids in contact now (including ones within the separation time)."""
        return tuple(sorted(self._last_seen))

    def update(
        self,
        stamp: float,
        touching: dict[str, tuple[float, float, float]],
        position: tuple[float, float, float],
        velocity_before: tuple[float, float, float],
    ) -> list[CollisionEvent]:
        """Feed the solids touched in this step (name -> a contact point); return the new collision events."""
        events: list[CollisionEvent] = []
        for name, point in touching.items():
            if name not in self._last_seen:
                speed = math.sqrt(sum(v * v for v in velocity_before))
                if name != "floor" or speed >= self.landing_speed:
                    events.append(CollisionEvent(stamp, tuple(position), tuple(point), name, speed))
            self._last_seen[name] = stamp
        ended = [
            n for n, t in self._last_seen.items() if n not in touching and stamp - t >= self.separation_time
        ]
        for name in ended:
            del self._last_seen[name]
        return events
