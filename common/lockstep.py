"""Lockstep bookkeeping: the time grid, edge delays, producers' progress and liveliness, the watermark, this
node's own progress reports and stall detection (ARCHITECTURE.md §Time; semantics in common/node.py).

Pure: no Zenoh, no threads, no clock of its own (wall times are arguments), so every rule here is tested with
plain values. The node feeds it what arrives and asks it how far it may go.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from quadscout.common.config import StackParams

RESTART_AFTER = 1.0  # s: a node whose first watermark is later than this joined a running stack
TIME_RESOLUTION = 9  # decimal places (1 ns): the grid every lockstep time is compared on


def sim_time(t: float) -> float:
    """`t` (s) on the 1 ns lockstep grid.

    Progress accumulates float error around the delayed cycles (3.9999999999999996 after many + 0.05), and
    one ulp below 4.0 plus 0.05 rounds to exactly 4.0 + 0.05: a node would pass the release of a message
    stamped 4.0 that its producer had not sent yet. Releases, watermarks and progress all live on this grid,
    so equal means equal.
    """
    return round(t, TIME_RESOLUTION)


def edge_delay(st: StackParams, consumer: str, producer: str) -> float:
    """The lockstep delay (s) of the edge producer → consumer under the stack params `st` (StackParams).

    0 when the producer comes earlier in `st.services` (synchronous), else `st.lockstep_delay` (a feedback
    edge); the sim's inputs and the services it only paces against take `st.lag` where given.
    """
    order = list(st.services)
    position = order.index(consumer) if consumer in order else len(order)
    if producer in order and order.index(producer) < position:
        return 0.0
    return st.lag.get(producer, st.lockstep_delay) if consumer == "sim" else st.lockstep_delay


@dataclass
class Upstream:
    """A producer this node's watermark depends on. Times in s of sim time; `last_change` in wall s."""

    name: str
    delay: float
    progress: float
    alive: bool = False
    wait_when_dead: bool = False
    last_change: float = field(default_factory=time.monotonic)
    baseline: dict[str, int] = field(default_factory=dict)  # its seqs when we joined (restarts)
    reports: deque = field(default_factory=deque)  # progress reports not yet applicable: (stamp, seqs, wall)

    def limit(self) -> float:
        """The latest release stamp (s) this producer lets the node handle."""
        return sim_time(self.progress + self.delay)


class Upstreams:
    """Who holds a node back: the producers it tracks (their progress and pending reports), the services it
    only watches (liveliness), and which services are alive and have ever come up.

    A tracked producer that dies holds the watermark for `restart_wait` wall s (the supervisor restarts it,
    and nothing downstream may run ahead of a producer that is restarting: it would handle its own timers
    against inputs that never came), for ever with `wait_when_dead` (the sim), and then no more: the node goes
    on without it."""

    def __init__(self, restart_wait: float = 0.0) -> None:
        self.restart_wait = restart_wait
        self.tracked: dict[str, Upstream] = {}
        self.watched: set[str] = set()  # services waited for only while they are gone (see Node.watch)
        self.alive: set[str] = set()
        self.seen_alive: set[str] = set()  # every service that has come up once (until then it may be starting)

    def joining(self, name: str, delay: float, wait_when_dead: bool) -> Upstream:
        """A new upstream for `name` on an edge of `delay` s, before any of its reports has been seen."""
        # A producer later in the order has nothing stamped before the start: let the node reach t = 0.
        start = -math.inf if delay == 0.0 else -delay
        return Upstream(name, delay, start, name in self.alive, wait_when_dead)

    def add(self, up: Upstream) -> None:
        self.tracked[up.name] = up

    def untrack(self, name: str) -> None:
        self.tracked.pop(name, None)
        self.watched.discard(name)

    def watch(self, name: str) -> None:
        if name not in self.tracked:
            self.watched.add(name)

    def set_alive(self, service: str, alive: bool, wall: float) -> Upstream | None:
        """Record a liveliness change at wall time `wall`; returns the tracked upstream it concerns, if any."""
        (self.alive.add if alive else self.alive.discard)(service)
        if alive:
            self.seen_alive.add(service)
        up = self.tracked.get(service)
        if up is not None:
            up.alive = alive
            up.last_change = wall
        return up

    def on_report(self, service: str, stamp: float, seqs: dict[str, int], wall: float) -> None:
        """A progress report of `service` (received at wall time `wall`), applied once its data is in."""
        up = self.tracked.get(service)
        if up is not None:
            up.reports.append((stamp, seqs, wall))

    def reports_pending(self) -> bool:
        """Whether a report waits for data that has not arrived (the node then looks again soon)."""
        return any(up.reports for up in self.tracked.values())

    def apply_reports(self, subs: Iterable[Any], wall: float, wait: float) -> list[tuple[Upstream, float, dict, list]]:
        """Advance each producer's progress through the reports whose announced messages have all arrived.

        `subs`: the node's subscriptions (topic, producer, last_seq). A report whose messages are still missing
        after `wait` wall s is applied anyway (a message that never decoded, or we joined late): those come
        back as (upstream, stamp, seqs, missing subscriptions), for the node to count and say.
        """
        forced = []
        for up in self.tracked.values():
            while up.reports:
                stamp, seqs, arrived = up.reports[0]
                missing = [s for s in subs if s.producer == up.name and s.last_seq < int(seqs.get(s.topic, 0))]
                if missing:
                    if wall - arrived < wait:
                        break
                    forced.append((up, stamp, seqs, missing))
                up.reports.popleft()
                stamp = sim_time(stamp)
                if stamp > up.progress:
                    up.progress = stamp
                    up.last_change = wall
        return forced

    def holds(self, up: Upstream, wall: float | None = None) -> bool:
        """Whether `up` limits the watermark at wall time `wall` (default now): alive, not yet come up (still
        starting), waited for when dead, or dead for less than restart_wait (being restarted)."""
        if up.alive or up.wait_when_dead or up.name not in self.seen_alive:
            return True
        return (time.monotonic() if wall is None else wall) - up.last_change < self.restart_wait

    def given_up(self, wall: float | None = None) -> list[str]:
        """The tracked producers dead for longer than restart_wait that no longer hold the node."""
        return [up.name for up in self.tracked.values() if not self.holds(up, wall)]

    def gone(self) -> str:
        """A watched service that came up and is now gone ('' when none)."""
        for name in self.watched:
            if name in self.seen_alive and name not in self.alive:
                return name
        return ""

    def watermark(self, handled: float, wall: float | None = None) -> float:
        """Every input with release stamp ≤ this (s) can be handled now (inf when nothing limits it).

        `handled`: what the node has already handled; a watched service that is gone holds it there. `wall`:
        the wall time (default now) against which a dead producer's restart_wait is measured.
        """
        if self.watched and self.gone():
            return sim_time(handled) if math.isfinite(handled) else -math.inf
        w = math.inf
        for up in self.tracked.values():
            if up.limit() < w and self.holds(up, wall):
                w = up.limit()
        return w

    def waiting_on(self, wall: float | None = None) -> str:
        """The producer that limits the watermark now ('' when none)."""
        gone = self.gone() if self.watched else ""
        if gone:
            return gone
        best, name = math.inf, ""
        for up in self.tracked.values():
            if up.limit() < best and self.holds(up, wall):
                best, name = up.limit(), up.name
        return name


class ProgressReports:
    """This node's own progress: every input stamped ≤ `done` (s) is finished. A report goes out at most once
    per `sync_period` of sim time (the first always, and every one when the period is 0)."""

    def __init__(self, sync_period: float) -> None:
        self.sync_period = sync_period
        self.done = -math.inf
        self.reported = -math.inf

    def advance(self, done: float) -> bool:
        """Move to `done` (s, on the grid); True when this is a report to publish (stamped `self.done`)."""
        done = sim_time(done)
        if not math.isfinite(done) or done <= self.done:
            return False
        self.done = done
        q = self.sync_period
        if self.reported == -math.inf or q <= 0 or math.floor(done / q + 1e-9) > math.floor(self.reported / q + 1e-9):
            self.reported = done
            return True
        return False


class StallWatch:
    """Says once that the producer a node waits for has made no progress for `limit` wall seconds, and again
    only after it has moved."""

    def __init__(self, limit: float) -> None:
        self.limit = limit
        self.warned = False

    def check(self, up: Upstream | None, wall: float) -> float | None:
        """The idle wall seconds of `up` (the upstream waited on) when it is time to warn, else None."""
        if up is None:
            return None
        idle = wall - up.last_change
        if idle > self.limit and not self.warned:
            self.warned = True
            return idle
        if idle <= self.limit:
            self.warned = False
        return None
