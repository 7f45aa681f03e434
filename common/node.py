"""The service runtime: queues, sim-time timers, lockstep progress, heartbeat.

A service is a `Node`. It subscribes to topics with a handler, sets sim-time timers, and publishes; the
node's own loop (one thread, the service's) calls the handlers. Zenoh callbacks only append the raw sample
to an inbox, so no callback ever blocks Zenoh.

Lockstep (ARCHITECTURE.md §Time). The stack config lists the services in dependency order. An input whose
producer comes earlier in that order is *synchronous*: a message stamped t is handled once the producer
reports (on `sync/<producer>`) that it has finished every input stamped ≤ t. An input that flows against
the order (cmd/vel into sim, slam/pose into estimator, flight/status into navigation) is *delayed*: a
message stamped t is handled at t + lockstep_delay, and the producer only has to have reached
(now − delay). Delayed edges break the cycles, so the stack never deadlocks; handling every message at a
time that depends only on stamps makes a run at rtf = max fly exactly as a run at rtf = 1, and repeat.

The watermark W of a node is min over its producers of (progress + delay). The node handles, in order of
(release stamp, subscription order, arrival), every queued message and due timer with release ≤ W, then
reports W as its own progress. A service that also produces time (the sim) drives its own loop with
`pump`, `watermark`, `process_until` and `report_progress`.

Without lockstep (a real vehicle), messages are handled as they come — sensor topics through a
latest-value slot, commands and events FIFO — and timers follow the newest stamp seen (the clock).
"""

from __future__ import annotations

import argparse
import heapq
import logging
import math
import os
import signal
import sys
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import Bus, open_session
from quadscout.common.config import (
    Config,
    ConfigError,
    StackParams,
    add_config_args,
    from_args,
    service_module,
)

log = logging.getLogger("quadscout.node")

RESTART_AFTER = 1.0  # s: a node whose first watermark is later than this joined a running stack
TIME_RESOLUTION = 9  # decimal places (1 ns): the grid every lockstep time is compared on
DATA, TIMER = 0, 1  # at equal stamps a message is handled before a timer, so a tick sees the data of its stamp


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
class _Subscription:
    index: int
    topic: str
    key: str
    cls: type | None
    handler: Callable[[Any], None]
    producer: str | None
    latest_only: bool
    pending: int = 0  # arrival number of the newest queued message (latest-only mode)
    last_seq: int = 0  # header.seq of the newest message received


@dataclass
class _Upstream:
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


class _Event(NamedTuple):
    """A queued message or timer tick. Ordered as a tuple, by (release, kind, index, arrival): no two events
    tie on those (arrival counts messages; a timer has one tick queued), so the payload is never compared.
    A tuple, not an order=True dataclass: the heap compares events ~10 times each, 3x faster as tuples."""

    release: float
    kind: int
    index: int
    arrival: int
    payload: Any = None


class Node:
    """One service's connection to the stack. See the module docstring for the semantics."""

    def __init__(self, service: str, cfg: Config, *, session: Any = None) -> None:
        st = cfg.stack
        self.service = K.check_name("service", service)
        self.cfg = cfg
        self.keys = K.Keys(st.vehicle)
        self.lockstep = st.lockstep
        self.order = list(st.services)
        self.bus = Bus(service, st.vehicle, session if session is not None else open_session(cfg.zenoh))
        self.counters: dict[str, Any] = defaultdict(int)
        self.now = 0.0
        self._inbox: deque = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._subs: dict[str, _Subscription] = {}
        self._polled: list[tuple[_Subscription, Callable[[], list[tuple[bytes, str]]]]] = []  # see subscribe
        self._upstreams: dict[str, _Upstream] = {}
        self._watched: set[str] = set()  # services waited for only while they are gone (see watch)
        self._seen_alive: set[str] = set()  # every service that has come up once (until then it may be starting)
        self._events: list[_Event] = []
        self._arrivals = 0
        self._timers: list[tuple[float, Callable[[float], None], int]] = []
        self._alive: set[str] = set()
        self._latest_stamp = -math.inf
        self._reported = -math.inf
        self._done = -math.inf
        self._handled = -math.inf  # every message released at or before this has been handled
        self._errors_logged: set[tuple[str, str]] = set()
        self._started = time.monotonic()
        self._stall_warned = False
        self._hb_thread: threading.Thread | None = None
        self.progress_wait = 1.0  # wall s to wait for the messages a progress report announces
        self._timers_started = False
        self.bus.subscribe_liveliness(self._on_liveliness)

    # --- configuration of the node ------------------------------------------------------------------
    def producer_of(self, topic: str) -> str | None:
        return self.cfg.stack.producers.get(topic, K.PRODUCERS.get(topic))

    def track(self, producer: str, *, wait_when_dead: bool = False) -> None:
        """Make this node's watermark depend on `producer`'s progress (lockstep only)."""
        if not self.lockstep or producer == self.service or producer not in self.order:
            return
        if producer in self._upstreams:
            self._upstreams[producer].wait_when_dead |= wait_when_dead
            return
        delay = edge_delay(self.cfg.stack, self.service, producer)
        # A producer later in the order has nothing stamped before the start: let the node reach t = 0.
        start = -math.inf if delay == 0.0 else -delay
        alive = producer in self._alive
        up = _Upstream(producer, delay, start, alive, wait_when_dead)
        key = self.keys.progress(producer)
        # Its latest report, if it is already running (we are a restarted service): what it published
        # before that report we will never see, so it is our baseline.
        for reply in self.bus.session.get(key, timeout=1.0):
            if reply.ok is not None:
                prog = self.bus.decode(key, reply.ok.payload.to_bytes(), str(reply.ok.encoding), M.Progress)
                if prog is not None:
                    up.progress = max(up.progress, sim_time(prog.header.stamp))
                    up.baseline = {t: int(v) for t, v in prog.seqs.items()}
        self._upstreams[producer] = up
        for sub in self._subs.values():
            if sub.producer == producer:
                sub.last_seq = max(sub.last_seq, up.baseline.get(sub.topic, 0))
        self.bus.subscribe_raw(key, self._on_raw)

    def untrack(self, producer: str) -> None:
        """Stop waiting for `producer` (the sim's on_stall = "go_on")."""
        self._upstreams.pop(producer, None)
        self._watched.discard(producer)

    def watch(self, service: str) -> None:
        """Hold this node's watermark while `service`, once it has come up, is gone (lockstep only).

        Liveliness only: no progress reports are taken, so it costs no messages. For a service whose progress
        already bounds this node's through others (the sim and the mapper: the mapper's progress bounds
        navigation's, navigation's bounds flight's, flight's the sim's).
        """
        if self.lockstep and service != self.service and service not in self._upstreams:
            self._watched.add(service)

    def subscribe(self, topic: str, handler: Callable[[Any], None], *, queue: str = "fifo",
                  latched: bool = False) -> None:
        """Call `handler(msg)` from the node loop for every message on `topic`.

        queue: "latest" keeps only the newest unhandled message (sensor data) when not in lockstep;
        "fifo" keeps all. In lockstep every message is handled, in order.
        """
        if queue not in ("latest", "fifo"):
            raise ValueError(f"queue must be 'latest' or 'fifo', not {queue!r}")
        key = self.keys.data(topic)
        producer = self.producer_of(topic)
        sub = _Subscription(len(self._subs), topic, key, M.expected_type(topic), handler, producer,
                            queue == "latest" and not self.lockstep)
        self._subs[key] = sub
        if producer is not None:
            self.track(producer)
            up = self._upstreams.get(producer)
            if up is not None:
                sub.last_seq = up.baseline.get(topic, 0)
        if producer in self._upstreams and not latched:
            # In lockstep a tracked producer's message waits for that producer's progress report, and the
            # report wakes the loop: the message itself needs no callback and no wake-up (docs/architecture.md).
            self._polled.append((sub, self.bus.subscribe_polled(key)))
        else:
            self.bus.subscribe_raw(key, self._on_raw, latched=latched)

    def timer(self, period: float, handler: Callable[[float], None]) -> None:
        """Call `handler(stamp)` at every multiple of `period` seconds of sim time."""
        if not period > 0:
            raise ValueError("timer period must be positive")
        self._timers.append((period, handler, 0))
        idx = len(self._timers) - 1
        heapq.heappush(self._events, _Event(0.0, TIMER, idx, 0))
        if not self.lockstep:
            self.bus.subscribe_raw(self.keys.data(K.SIM_CLOCK), self._on_raw)

    def publish(self, topic: str, msg: Any, *, latched: bool = False) -> None:
        self.bus.publish(topic, msg, latched=latched)

    def header(self, frame: str = "world", stamp: float | None = None) -> M.Header:
        """A header stamped now (the sim time of the event being handled)."""
        return M.Header(self.now if stamp is None else stamp, 0, frame)

    # --- inbound ------------------------------------------------------------------------------------
    def _on_raw(self, key: str, payload: bytes, encoding: str) -> None:  # Zenoh thread: no work here
        self._inbox.append((key, payload, encoding))
        self._wake.set()

    def _on_liveliness(self, service: str, alive: bool) -> None:  # Zenoh thread
        self._inbox.append(("@live", service, alive))
        self._wake.set()

    def pump(self) -> int:
        """Decode what arrived and queue it; returns the number of samples taken in."""
        inbox = self._inbox
        # What the callbacks delivered first, then the polled queues: a progress report taken here was
        # received after every message it announces, which is by now in its polled queue.
        delivered = [inbox.popleft() for _ in range(len(inbox))]
        n = len(delivered)
        for sub, drain in self._polled:
            for payload, encoding in drain():
                n += 1
                self._take(sub, payload, encoding)
        for key, payload, encoding in delivered:
            if key == "@live":
                self._set_alive(payload, encoding)
                continue
            sub = self._subs.get(key)
            if sub is None:
                self._on_progress_or_clock(key, payload, encoding)
            else:
                self._take(sub, payload, encoding)
        self.counters["samples_in"] += n
        self._apply_reports()
        return n

    def _take(self, sub: _Subscription, payload: bytes, encoding: str) -> None:
        """Decode one data sample and queue it at its release stamp."""
        msg = self.bus.decode(sub.key, payload, encoding, sub.cls)
        if msg is None:
            return
        self.bus.msgs_in[sub.topic] += 1
        if msg.header.seq > sub.last_seq:
            sub.last_seq = msg.header.seq
        stamp = msg.header.stamp
        if stamp > self._latest_stamp:
            self._latest_stamp = stamp
        up = self._upstreams.get(sub.producer) if sub.producer else None
        release = sim_time(stamp + (up.delay if up else 0.0)) if self.lockstep else -math.inf
        if self.lockstep and release <= self._handled:
            self.counters["late_messages"] += 1
            self._log_once(("late", sub.topic), "%s: %s stamped %.3f arrived after this node passed t=%.3f "
                           "(%s at %.3f): the run is no longer reproducible", self.service, sub.topic, stamp,
                           self._handled, sub.producer, up.progress if up else math.nan)
        self._arrivals += 1
        if sub.latest_only:
            sub.pending = self._arrivals
        order = sub.index if self.lockstep else 0  # free-running: arrival order across topics
        heapq.heappush(self._events, _Event(release, DATA, order, self._arrivals, (sub, msg)))

    def _apply_reports(self) -> None:
        """Advance each producer's progress through the reports whose announced messages have all arrived."""
        now = time.monotonic()
        for up in self._upstreams.values():
            while up.reports:
                stamp, seqs, arrived = up.reports[0]
                missing = [s for s in self._subs.values()
                           if s.producer == up.name and s.last_seq < int(seqs.get(s.topic, 0))]
                if missing:
                    if now - arrived < self.progress_wait:
                        break
                    # a message it announced never decoded (or we joined late): go on, and say so
                    self.counters["progress_forced"] += 1
                    self._log_once(("forced", up.name), "%s: %s reported t=%.3f but %s never arrived within %.1f s",
                                   self.service, up.name, stamp,
                                   ", ".join(f"{s.topic} #{seqs.get(s.topic)} (have #{s.last_seq})" for s in missing),
                                   self.progress_wait)
                up.reports.popleft()
                stamp = sim_time(stamp)
                if stamp > up.progress:
                    up.progress = stamp
                    up.last_change = now

    def _on_progress_or_clock(self, key: str, payload: bytes, encoding: str) -> None:
        topic = key[len(self.keys.prefix):] if key.startswith(self.keys.prefix) else key
        msg = self.bus.decode(key, payload, encoding)
        if msg is None:
            return
        if isinstance(msg, M.Progress):
            up = self._upstreams.get(msg.service)
            if up is not None:
                up.reports.append((msg.header.stamp, msg.seqs, time.monotonic()))
        if msg.header.stamp > self._latest_stamp and (topic == K.SIM_CLOCK or isinstance(msg, M.Progress)):
            self._latest_stamp = msg.header.stamp

    def _set_alive(self, service: str, alive: bool) -> None:
        (self._alive.add if alive else self._alive.discard)(service)
        if alive:
            self._seen_alive.add(service)
        up = self._upstreams.get(service)
        if up is not None:
            up.alive = alive
            up.last_change = time.monotonic()
            if not alive and not up.wait_when_dead:
                log.warning("%s: %s is gone; going on without waiting for it", self.service, service)

    def alive(self) -> set[str]:
        return set(self._alive)

    # --- the watermark and processing ---------------------------------------------------------------
    def _holds(self, up: _Upstream) -> bool:
        """Whether `up` limits the watermark: alive, waited for when dead, or not yet come up (still starting)."""
        return up.alive or up.wait_when_dead or up.name not in self._seen_alive

    def _gone(self) -> str:
        """A watched service that came up and is now gone ('' when none)."""
        for name in self._watched:
            if name in self._seen_alive and name not in self._alive:
                return name
        return ""

    def watermark(self) -> float:
        """Every input with release stamp ≤ this can be handled now (inf when nothing limits it)."""
        if not self.lockstep:
            return math.inf
        if self._watched and self._gone():
            return sim_time(self._handled) if math.isfinite(self._handled) else -math.inf
        w = math.inf
        for up in self._upstreams.values():
            if self._holds(up):
                w = min(w, up.limit())
        return w

    def waiting_on(self) -> str:
        """The producer that limits the watermark now ('' when none)."""
        gone = self._gone() if self._watched else ""
        if gone:
            return gone
        best, name = math.inf, ""
        for up in self._upstreams.values():
            if self._holds(up) and up.limit() < best:
                best, name = up.limit(), up.name
        return name

    def _start_timers(self, at: float) -> None:
        """Timers begin at the first tick ≥ `at`: a service restarted mid-run does not replay missed ticks."""
        self._timers_started = True
        if at <= RESTART_AFTER:  # a normal start: the sim has not stepped before every service was up
            return
        self._events = [e for e in self._events if e.kind != TIMER]
        for idx, (period, handler, _) in enumerate(self._timers):
            k = math.ceil(at / period - 1e-9)
            self._timers[idx] = (period, handler, k)
            self._events.append(_Event(sim_time(k * period), TIMER, idx, 0))
        heapq.heapify(self._events)

    def process_until(self, horizon: float) -> int:
        """Handle every queued message and due timer released at or before `horizon`; returns how many."""
        timer_horizon = min(horizon, self._latest_stamp)
        self._handled = max(self._handled, horizon)
        if not self._timers_started and math.isfinite(timer_horizon):
            self._start_timers(timer_horizon)
        events = self._events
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
                period, handler, k = self._timers[ev.index]
                self.now = ev.release
                self._timers[ev.index] = (period, handler, k + 1)
                heapq.heappush(events, _Event(sim_time((k + 1) * period), TIMER, ev.index, 0))
                self._call(handler, ev.release, f"timer {period}s")
            else:
                sub, msg = ev.payload
                if sub.latest_only and ev.arrival != sub.pending:
                    self.counters["dropped_stale"] += 1
                    continue
                self.now = msg.header.stamp if ev.release == -math.inf else ev.release
                self._call(sub.handler, msg, sub.topic)
            n += 1
        return n

    def _log_once(self, sig: tuple[str, str], fmt: str, *args: Any) -> None:
        if sig not in self._errors_logged:
            self._errors_logged.add(sig)
            log.warning(fmt, *args)

    def _call(self, handler: Callable, arg: Any, what: str) -> None:
        try:
            handler(arg)
        except Exception as e:  # a service must survive any input: log once per kind of failure, count
            self.counters["handler_errors"] += 1
            sig = (what, type(e).__name__)
            if sig not in self._errors_logged:
                self._errors_logged.add(sig)
                log.exception("%s: handler for %s failed (counted; further ones only counted): %s",
                              self.service, what, e)

    def report_progress(self, done: float) -> None:
        """Tell the stack this node has finished every input stamped ≤ `done` (lockstep)."""
        done = sim_time(done)
        if not self.lockstep or not math.isfinite(done) or done <= self._done:
            return
        self._done = done
        q = self.cfg.stack.sync_period
        if self._reported == -math.inf or q <= 0 or math.floor(done / q + 1e-9) > math.floor(self._reported / q + 1e-9):
            self._reported = done
            msg = M.Progress(M.Header(done, 0, "world"), self.service, self.bus.last_seqs())
            payload, enc = M.encode(msg)
            self.bus.publish_raw(self.keys.progress(self.service), payload, enc, latched=True)

    def wait(self, timeout: float) -> None:
        """Sleep until something arrives or `timeout` wall seconds pass."""
        # a report left waiting (see _apply_reports) came before its data, and polled data wakes nobody: look again soon
        if any(up.reports for up in self._upstreams.values()):
            timeout = min(timeout, 0.002)
        if not self._inbox:
            self._wake.wait(timeout)
        self._wake.clear()

    def spin_once(self, timeout: float = 0.05) -> int:
        self._wake.clear()
        self.pump()
        w = self.watermark()
        n = self.process_until(w)
        # Nothing left below W: every output of stamp ≤ W is out, so W is this node's progress. W = -inf (a
        # producer has not reported yet) claims nothing; W = +inf (nothing limits this node) is the newest stamp.
        done = self._latest_stamp if w == math.inf else w
        self.report_progress(done)
        if n == 0:
            self._check_stall()
            self.wait(timeout)
        return n

    def _check_stall(self) -> None:
        if not self.lockstep:
            return
        limit = self.cfg.stack.stall_timeout
        name = self.waiting_on()
        up = self._upstreams.get(name)
        if up is None:
            return
        idle = time.monotonic() - up.last_change
        if idle > limit and not self._stall_warned:
            self._stall_warned = True
            log.warning("%s: waiting for %s: no progress past t=%.3f for %.1f s", self.service, name,
                        up.progress, idle)
        elif idle <= limit:
            self._stall_warned = False

    # --- lifecycle ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Announce the service (liveliness token) and start the 1 Hz heartbeat."""
        self.bus.declare_alive()
        self._hb_thread = threading.Thread(target=self._heartbeat_loop, name="heartbeat", daemon=True)
        self._hb_thread.start()

    def wait_alive(self, services: list[str], timeout: float) -> list[str]:
        """Wait until every service in `services` is alive; returns the ones still missing."""
        deadline = time.monotonic() + timeout
        while not self._stop.is_set():
            self.pump()
            missing = [s for s in services if s not in self._alive]
            if not missing or time.monotonic() > deadline:
                return missing
            self.wait(0.05)
        return list(services)

    def run(self) -> None:
        """Handle inputs until stop() or a signal."""
        while not self._stop.is_set():
            self.spin_once()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def heartbeat(self) -> M.Heartbeat:
        counters = dict(self.counters)
        if self.lockstep:
            w = self.watermark()
            counters["watermark"] = w if math.isfinite(w) else -1.0
            counters["waiting_on"] = self.waiting_on()
            counters["queued"] = len(self._events) - len(self._timers)
        last = self._done if math.isfinite(self._done) else (
            self.now if self.now or self._latest_stamp > -math.inf else math.nan)
        return M.Heartbeat(
            M.Header(self.now, 0, "world"), self.service, os.getpid(), time.monotonic() - self._started,
            float(last), dict(self.bus.msgs_in), dict(self.bus.msgs_out), dict(self.bus.decode_errors),
            {k: (float(v) if isinstance(v, float) else v) for k, v in counters.items()})

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(1.0):
            try:
                payload, enc = M.encode(self.heartbeat())
                self.bus.publish_raw(self.keys.heartbeat(self.service), payload, enc)
            except Exception as e:  # the heartbeat must never take the service down
                log.debug("heartbeat failed: %s", e)

    def close(self) -> None:
        self.stop()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=2.0)
        self.bus.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def setup_logging(service: str, level: str = "INFO") -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s", stream=sys.stderr)


def service_arg_parser(service: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m {service_module(service)}", description=f"quadscout {service} service")
    add_config_args(p)
    p.add_argument("--log-level", default="INFO")
    return p


def run_service(service: str, setup: Callable[[Node], Any], argv: list[str] | None = None,
                loop: Callable[[Node, Any], None] | None = None) -> int:
    """The whole life of a service process: parse args, load config, build the node, run, shut down.

    `setup(node)` subscribes and sets timers (and may return state); `loop(node, state)`, when given,
    replaces the standard `node.run()` (the sim drives its own time). SIGINT and SIGTERM stop it cleanly.
    """
    args = service_arg_parser(service).parse_args(argv)
    setup_logging(service, args.log_level)
    try:
        cfg = from_args(args)
    except ConfigError as e:
        log.error("%s: bad config: %s", service, e)
        return 2
    try:
        node = Node(service, cfg)
    except ConnectionError as e:
        log.error("%s: %s", service, e)
        return 3
    signal.signal(signal.SIGINT, lambda *_: node.stop())
    signal.signal(signal.SIGTERM, lambda *_: node.stop())
    with node:
        try:
            state = setup(node)
        except (ValueError, OSError) as e:  # a bad map file, a missing file: say which, don't trace back
            log.error("%s: cannot start: %s", service, e)
            return 2
        node.start()
        prof = None
        if os.environ.get("QUADSCOUT_PROFILE"):  # a cProfile of the service's loop, for docs/benchmarks.md
            import cProfile
            prof = cProfile.Profile()
            prof.enable()
        if loop is None:
            node.run()
        else:
            loop(node, state)
        if prof is not None:
            prof.disable()
            prof.dump_stats(f"{os.environ['QUADSCOUT_PROFILE']}_{service}.prof")
        finish = getattr(state, "on_shutdown", None)
        if finish is not None:
            finish()
    return 0
