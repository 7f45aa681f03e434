"""A node's pending work in handling order: decoded messages at their release stamps, and sim-time timer ticks.

Pure: no Zenoh and no threads. The node hands it raw samples (`take`, with the bus's decoder injected) and
asks it to handle everything released up to a horizon (`process_until`, with the node's handler call
injected); the ordering rules of common/node.py's docstring live here.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

from quadscout.common.lockstep import RESTART_AFTER, Upstream, sim_time

DATA, TIMER = 0, 1  # at equal stamps a message is handled before a timer, so a tick sees the data of its stamp


@dataclass
class Subscription:
    """One subscribed topic: its handler, its producer (None when no service is known to publish it), and
    what has arrived on it."""

    index: int
    topic: str
    key: str
    cls: type | None
    handler: Callable[[Any], None]
    producer: str | None
    latest_only: bool
    pending: int = 0  # arrival number of the newest queued message (latest-only mode)
    last_seq: int = 0  # header.seq of the newest message received
    batch: bool = False  # a batch topic: each message is handled as its samples, one at a time


class Event(NamedTuple):
    """A queued message or timer tick. Ordered as a tuple, by (release, kind, index, arrival): no two events
    tie on those (arrival counts messages; a timer has one tick queued), so the payload is never compared.
    A tuple, not an order=True dataclass: the heap compares events ~10 times each, 3x faster as tuples."""

    release: float
    kind: int
    index: int
    arrival: int
    payload: Any = None


# decode(key, payload, encoding, expected type) -> the message, or None for a bad one (counted by the decoder)
Decoder = Callable[[str, bytes, str, "type | None"], Any]
# call(now, handler, argument, what): run one handler at sim time `now` (s); `what` names it in logs
Dispatch = Callable[[float, Callable, Any, str], None]


class EventQueue:
    """Messages and timer ticks of one node, handled in order of (release stamp, data before timers,
    subscription order, arrival) in lockstep, or as they come (latest-only topics keep their newest) without.

    upstreams: the node's tracked producers by name (shared, not copied: untracking one changes the delay of
    its later messages); msgs_in: topic → decoded messages (the bus's counter); counters: the node's counters
    (late_messages, dropped_stale); on_late(sub, stamp): told of a message released at or before what was
    already handled (the run is then no longer reproducible).
    """

    def __init__(self, lockstep: bool, upstreams: dict[str, Upstream], decode: Decoder, msgs_in: dict[str, int],
                 counters: dict[str, Any], on_late: Callable[[Subscription, float], None]) -> None:
        self.lockstep = lockstep
        self.events: list[Event] = []
        self.timers: list[tuple[float, Callable[[float], None], int]] = []  # (period, handler, next tick k)
        self.arrivals = 0
        self.latest_stamp = -math.inf  # the newest stamp seen (data, clock, progress): free-running timers follow it
        self.handled = -math.inf  # every message released at or before this has been handled
        self.timers_started = False
        self._upstreams = upstreams
        self._decode = decode
        self._msgs_in = msgs_in
        self._counters = counters
        self._on_late = on_late

    def add_timer(self, period: float, handler: Callable[[float], None]) -> None:
        """Tick `handler(stamp)` at every multiple of `period` (s > 0) of sim time, from 0."""
        self.timers.append((period, handler, 0))
        heapq.heappush(self.events, Event(0.0, TIMER, len(self.timers) - 1, 0))

    def saw_stamp(self, stamp: float) -> None:
        """A stamp seen outside the data (the sim clock, a progress report): timers may run up to it."""
        if stamp > self.latest_stamp:
            self.latest_stamp = stamp

    def messages_queued(self) -> int:
        return len(self.events) - len(self.timers)

    def take(self, sub: Subscription, payload: bytes, encoding: str) -> Any:
        """Decode one data sample of `sub` and queue it at its release stamp; returns the message (None for
        a bad one, dropped). A batch is queued as its samples, each at its own release stamp, as if each had
        come on its own."""
        msg = self._decode(sub.key, payload, encoding, sub.cls)
        if msg is None:
            return None
        self._msgs_in[sub.topic] += 1
        if msg.header.seq > sub.last_seq:
            sub.last_seq = msg.header.seq
        if not sub.batch:
            self._queue(sub, msg)
            return msg
        samples = msg.samples()
        for s in samples[-1:] if sub.latest_only else samples:
            self._queue(sub, s)
        return msg

    def _queue(self, sub: Subscription, msg: Any) -> None:
        stamp = msg.header.stamp
        if stamp > self.latest_stamp:
            self.latest_stamp = stamp
        up = self._upstreams.get(sub.producer) if sub.producer else None
        release = sim_time(stamp + (up.delay if up else 0.0)) if self.lockstep else -math.inf
        if self.lockstep and release <= self.handled:
            self._counters["late_messages"] += 1
            self._on_late(sub, stamp)
        self.arrivals += 1
        if sub.latest_only:
            sub.pending = self.arrivals
        order = sub.index if self.lockstep else 0  # free-running: arrival order across topics
        heapq.heappush(self.events, Event(release, DATA, order, self.arrivals, (sub, msg)))

    def start_timers(self, at: float) -> None:
        """Timers begin at the first tick ≥ `at` (s): a service restarted mid-run does not replay missed ticks."""
        self.timers_started = True
        if at <= RESTART_AFTER:  # a normal start: the sim has not stepped before every service was up
            return
        self.events = [e for e in self.events if e.kind != TIMER]
        for idx, (period, handler, _) in enumerate(self.timers):
            k = math.ceil(at / period - 1e-9)
            self.timers[idx] = (period, handler, k)
            self.events.append(Event(sim_time(k * period), TIMER, idx, 0))
        heapq.heapify(self.events)

    def process_until(self, horizon: float, call: Dispatch) -> int:
        """Handle, through `call`, every queued message released at or before `horizon` (s) and every timer
        tick due by then and by the newest stamp seen; returns how many handlers ran."""
        timer_horizon = min(horizon, self.latest_stamp)
        self.handled = max(self.handled, horizon)
        if not self.timers_started and math.isfinite(timer_horizon):
            self.start_timers(timer_horizon)
        events = self.events
        timers = self.timers
        n = 0
        while events:
            ev = events[0]
            if ev.kind == TIMER:
                if ev.release > timer_horizon:
                    break
            elif ev.release > horizon:
                break
            heapq.heappop(events)
            if ev.kind == TIMER:
                period, handler, k = timers[ev.index]
                timers[ev.index] = (period, handler, k + 1)
                heapq.heappush(events, Event(sim_time((k + 1) * period), TIMER, ev.index, 0))
                call(ev.release, handler, ev.release, f"timer {period}s")
            else:
                sub, msg = ev.payload
                if sub.latest_only and ev.arrival != sub.pending:
                    self._counters["dropped_stale"] += 1
                    continue
                call(msg.header.stamp if ev.release == -math.inf else ev.release, sub.handler, msg, sub.topic)
            n += 1
        return n
