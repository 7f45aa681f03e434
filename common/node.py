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

Batch topics (sim/truth, sensor/imu, state/pose: common/messages.py `batch`): in lockstep a producer's
samples go out together at its next progress report, in one message that also carries the report, and a
consumer handles them one at a time, each at its own release stamp, as if each had come alone. A consumer
that takes such a topic takes its producer's reports from it and not from sync/<producer>. Before it sleeps,
a node lets only the reports of the producer that limits its watermark wake it.

Without lockstep (a real vehicle), messages are handled as they come — sensor topics through a
latest-value slot, commands and events FIFO — and timers follow the newest stamp seen (the clock); a sample
of a batch topic goes out at once, a batch of one.

The parts, each testable without Zenoh: common/inbox.py (the hand-off from Zenoh's threads), common/events.py
(messages and timer ticks in handling order), common/lockstep.py (the time grid, edge delays, producers'
progress and liveliness → the watermark, this node's progress reports, stall detection),
common/heartbeat.py and common/profiling.py. `Node` wires them to the bus.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import signal
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any, Protocol

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import Bus, generation, open_session
from quadscout.common.config import (
    Config,
    ConfigError,
    add_config_args,
    from_args,
    service_module,
)
from quadscout.common.events import EventQueue, Subscription
from quadscout.common.heartbeat import HeartbeatThread, heartbeat_message, last_stamp
from quadscout.common.inbox import LIVELINESS, Inbox
from quadscout.common.lockstep import (
    ProgressReports,
    StallWatch,
    Upstream,
    Upstreams,
    edge_delay,
    sim_time,
)
from quadscout.common.profiling import cpu_parts, profiled

# sim_time and edge_delay are part of the runtime's interface (tests, docs/architecture.md): re-exported here
__all__ = ["Node", "edge_delay", "run_service", "service_arg_parser", "setup_logging", "sim_time"]

log = logging.getLogger("quadscout.node")

_Upstream = Upstream  # the name tests and tools have used


class Node:
    """One service's connection to the stack. See the module docstring for the semantics.

    The node wires its collaborators to the bus: an Inbox (Zenoh callbacks → the loop), Upstreams (producers'
    progress and liveliness → the watermark), an EventQueue (messages and timers in handling order),
    ProgressReports (its own `sync/<service>`), a StallWatch and a HeartbeatThread.
    """

    def __init__(self, service: str, cfg: Config, *, session: Any = None) -> None:
        st = cfg.stack
        self.service = K.check_name("service", service)
        self.cfg = cfg
        self.keys = K.Keys(st.vehicle)
        self.lockstep = st.lockstep
        self.order = list(st.services)
        # without lockstep (a real vehicle, a stack over two hosts) a congested or cut link drops, never blocks
        self.bus = Bus(service, st.vehicle, session if session is not None else open_session(cfg.zenoh),
                       block=st.lockstep)
        self.bus.batching = self.lockstep  # batch topics go out once per progress report (Bus.publish)
        if self.lockstep:
            # The batch topics this service produces go out at every report from the first one on, empty while
            # nothing has been sampled (an estimator not yet started): a consumer that takes this service's
            # reports from them is never left without one.
            self.bus.declare_batches([t for t, cls in M.TOPIC_TYPES.items()
                                      if hasattr(cls, "SAMPLE") and self.producer_of(t) == self.service])
        self.counters: dict[str, Any] = defaultdict(int)
        self.now = 0.0
        self.progress_wait = st.progress_wait  # wall s to wait for the messages a report announces
        self._stop = threading.Event()
        self._inbox = Inbox()
        self._producers = Upstreams(st.restart_wait)
        self._upstreams = self._producers.tracked  # name → Upstream (the queue reads their delays)
        self._queue = EventQueue(self.lockstep, self._upstreams, self.bus.decode, self.bus.msgs_in, self.counters,
                                 self._on_late)
        self._progress = ProgressReports(st.sync_period)
        self._progress_key = self.keys.progress(self.service)
        self._stall = StallWatch(st.stall_timeout)
        self._subs: dict[str, Subscription] = {}
        self._polled: list[tuple[Subscription, Callable[[], list[tuple[bytes, str]]]]] = []  # see subscribe
        self._errors_logged: set[tuple[str, str]] = set()
        self._given_up: set[str] = set()  # dead producers no longer waited for (restart_wait passed)
        self._quiet: dict[str, frozenset[str]] = {}  # limiting producer → the report keys that need not wake
        # producer → the key its progress reports come on: sync/<producer>, or the data key of a batch topic of
        # it this node takes (a carrier: each batch carries the producer's report, see Bus.flush)
        self._report_keys: dict[str, str] = {}
        self._report_subs: dict[str, Any] = {}  # producer → its sync/<producer> subscriber, while taken
        self._carriers: dict[str, Subscription] = {}  # data key → the carrier subscription
        self._started = time.monotonic()
        self._heartbeat = HeartbeatThread(self._publish_heartbeat, self._stop)
        self.cpu = self.bus.cpu = cpu_parts()  # QUADSCOUT_CPU_PARTS: this thread's CPU by part (profiling.py)
        self.bus.subscribe_liveliness(self._inbox.on_liveliness)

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
        up = self._producers.joining(producer, edge_delay(self.cfg.stack, self.service, producer), wait_when_dead)
        key = self.keys.progress(producer)
        # Its latest report, if it is already running (we are a restarted service): what it published
        # before that report we will never see, so it is our baseline.
        for _, payload, encoding in self.bus.latest(key, timeout=1.0):
            prog = self.bus.decode(key, payload, encoding, M.Progress)
            if prog is not None:
                up.progress = max(up.progress, sim_time(prog.header.stamp))
                up.baseline = {t: int(v) for t, v in prog.seqs.items()}
        self._producers.add(up)
        self._quiet.clear()
        for sub in self._subs.values():
            if sub.producer == producer:
                sub.last_seq = max(sub.last_seq, up.baseline.get(sub.topic, 0))
        self._report_keys[producer] = key
        self._report_subs[producer] = self.bus.subscribe_raw(key, self._inbox.on_sample)

    def _carried(self, producer: str, key: str) -> None:
        """`producer`'s reports ride on its batches on `key`, which this node takes: sync/ is not needed."""
        sub = self._report_subs.pop(producer, None)
        if sub is not None:
            self.bus.unsubscribe(sub)
        self._report_keys[producer] = key
        self._quiet.clear()

    def untrack(self, producer: str) -> None:
        """Stop waiting for `producer` (the sim's on_stall = "go_on")."""
        self._producers.untrack(producer)
        self._report_keys.pop(producer, None)
        self._quiet.clear()

    def watch(self, service: str) -> None:
        """Hold this node's watermark while `service`, once it has come up, is gone (lockstep only).

        Liveliness only: no progress reports are taken, so it costs no messages. For a service whose progress
        already bounds this node's through others (the sim and the mapper: the mapper's progress bounds
        navigation's, navigation's bounds flight's, flight's the sim's).
        """
        if self.lockstep and service != self.service:
            self._producers.watch(service)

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
        cls = M.expected_type(topic)
        sub = Subscription(len(self._subs), topic, key, cls, handler, producer,
                           queue == "latest" and not self.lockstep, batch=hasattr(cls, "SAMPLE"))
        self._subs[key] = sub
        if producer is not None:
            self.track(producer)
            up = self._upstreams.get(producer)
            if up is not None:
                sub.last_seq = up.baseline.get(topic, 0)
        if producer in self._upstreams and not latched and sub.batch:
            # a batch carries its producer's progress report: it wakes the loop as the report would, and the
            # report itself (sync/<producer>) is not taken (docs/architecture.md, "Time and lockstep")
            self._carriers[key] = sub
            self.bus.subscribe_raw(key, self._inbox.on_sample)
            self._carried(producer, key)
        elif producer in self._upstreams and not latched:
            # In lockstep a tracked producer's message waits for that producer's progress report, and the
            # report wakes the loop: the message itself needs no callback and no wake-up (docs/architecture.md).
            self._polled.append((sub, self.bus.subscribe_polled(key)))
        else:
            self.bus.subscribe_raw(key, self._inbox.on_sample, latched=latched)

    def retained(self, topic: str, timeout: float = 2.0) -> Any | None:
        """The newest message on this vehicle's `topic` that its publisher (latched) or the supervisor (retained,
        keys.RETAINED_TOPICS) still holds, decoded; None when nobody holds one. What a restarted service resumes
        from (blocks until the answers are in, at most `timeout` wall s)."""
        key = self.keys.data(topic)
        for k, payload, encoding in self.bus.latest(key, timeout):
            if k == key:
                return self.bus.decode(key, payload, encoding, M.expected_type(topic))
        return None

    def previous_run(self) -> M.Progress | None:
        """This service's own last progress report, if the stack still holds it (the supervisor retains every
        report): then this process is a restart, and the stack had handled everything up to its header.stamp
        (s) with the service's earlier run. None at a first start, or without a supervisor."""
        key = self.keys.progress(self.service)
        for _, payload, encoding in self.bus.latest(key, timeout=1.0):
            return self.bus.decode(key, payload, encoding, M.Progress)
        return None

    def is_restart(self) -> bool:
        """Whether this process is a restart of the service within a running stack: the stack holds its earlier
        run's progress report (lockstep), or the supervisor numbered this start above 0 (QUADSCOUT_GENERATION)."""
        return generation() > 0 or self.previous_run() is not None

    def timer(self, period: float, handler: Callable[[float], None]) -> None:
        """Call `handler(stamp)` at every multiple of `period` seconds of sim time."""
        if not period > 0:
            raise ValueError("timer period must be positive")
        self._queue.add_timer(period, handler)
        if not self.lockstep:
            self.bus.subscribe_raw(self.keys.data(K.SIM_CLOCK), self._inbox.on_sample)

    def publish(self, topic: str, msg: Any, *, latched: bool = False) -> None:
        self.bus.publish(topic, msg, latched=latched)

    def header(self, frame: str = "world", stamp: float | None = None) -> M.Header:
        """A header stamped now (the sim time of the event being handled)."""
        return M.Header(self.now if stamp is None else stamp, 0, frame)

    # --- inbound ------------------------------------------------------------------------------------
    def pump(self) -> int:
        """Decode what arrived and queue it; returns the number of samples taken in."""
        # What the callbacks delivered first, then the polled queues: a progress report taken here was
        # received after every message it announces, which is by now in its polled queue.
        delivered = self._inbox.take()
        n = len(delivered)
        take = self._queue.take
        cpu = self.cpu
        # Polled data waits for its producer's report, which comes through the inbox: with nothing delivered
        # and no report waiting for its data, the queues hold nothing that could be handled yet.
        polled = self._polled if delivered or self._producers.reports_pending() else ()
        for sub, drain in polled:
            prev = cpu.switch("zenoh") if cpu else ""
            samples = drain()
            if cpu:
                cpu.switch(prev)
            for payload, encoding in samples:
                n += 1
                take(sub, payload, encoding)
        for key, payload, encoding in delivered:
            if key == LIVELINESS:
                self._set_alive(payload, encoding)
                continue
            sub = self._subs.get(key)
            if sub is None:
                self._on_progress_or_clock(key, payload, encoding)
                continue
            msg = take(sub, payload, encoding)
            if msg is not None and key in self._carriers and math.isfinite(msg.progress):
                self._producers.on_report(sub.producer, msg.progress, msg.seqs, time.monotonic())
                self._queue.saw_stamp(msg.progress)
        self.counters["samples_in"] += n
        self._apply_reports()
        return n

    def _on_late(self, sub: Subscription, stamp: float) -> None:
        up = self._upstreams.get(sub.producer) if sub.producer else None
        self._log_once(("late", sub.topic), "%s: %s stamped %.3f arrived after this node passed t=%.3f "
                       "(%s at %.3f): the run is no longer reproducible", self.service, sub.topic, stamp,
                       self._queue.handled, sub.producer, up.progress if up else math.nan)

    def _apply_reports(self) -> None:
        """Advance each producer's progress through the reports whose announced messages have all arrived."""
        forced = self._producers.apply_reports(self._subs.values(), time.monotonic(), self.progress_wait)
        for up, stamp, seqs, missing in forced:
            # a message it announced never decoded (or we joined late): go on, and say so
            self.counters["progress_forced"] += 1
            self._log_once(("forced", up.name), "%s: %s reported t=%.3f but %s never arrived within %.1f s",
                           self.service, up.name, stamp,
                           ", ".join(f"{s.topic} #{seqs.get(s.topic)} (have #{s.last_seq})" for s in missing),
                           self.progress_wait)

    def _on_progress_or_clock(self, key: str, payload: bytes, encoding: str) -> None:
        topic = key[len(self.keys.prefix):] if key.startswith(self.keys.prefix) else key
        msg = self.bus.decode(key, payload, encoding)
        if msg is None:
            return
        if isinstance(msg, M.Progress):
            self._producers.on_report(msg.service, msg.header.stamp, msg.seqs, time.monotonic())
        if topic == K.SIM_CLOCK or isinstance(msg, M.Progress):
            self._queue.saw_stamp(msg.header.stamp)

    def _set_alive(self, service: str, alive: bool) -> None:
        up = self._producers.set_alive(service, alive, time.monotonic())
        if up is not None and not alive and not up.wait_when_dead:
            log.warning("%s: %s is gone; waiting up to %.0f s for it to come back", self.service, service,
                        self._producers.restart_wait)
        elif up is not None and alive and service in self._given_up:
            self._given_up.discard(service)
            log.warning("%s: %s is back", self.service, service)

    def alive(self) -> set[str]:
        return set(self._producers.alive)

    # --- the watermark and processing ---------------------------------------------------------------
    def watermark(self) -> float:
        """Every input with release stamp ≤ this can be handled now (inf when nothing limits it)."""
        if not self.lockstep:
            return math.inf
        return self._producers.watermark(self._queue.handled)

    def waiting_on(self) -> str:
        """The producer that limits the watermark now ('' when none)."""
        return self._producers.waiting_on()

    def process_until(self, horizon: float) -> int:
        """Handle every queued message and due timer released at or before `horizon`; returns how many."""
        return self._queue.process_until(horizon, self._call)

    def _log_once(self, sig: tuple[str, str], fmt: str, *args: Any) -> None:
        if sig not in self._errors_logged:
            self._errors_logged.add(sig)
            log.warning(fmt, *args)

    def _call(self, now: float, handler: Callable, arg: Any, what: str) -> None:
        """Run one handler at sim time `now` (s), surviving whatever it raises."""
        self.now = now
        cpu = self.cpu
        prev = cpu.switch("work") if cpu else ""
        try:
            handler(arg)
        except Exception as e:  # a service must survive any input: log once per kind of failure, count
            self.counters["handler_errors"] += 1
            sig = (what, type(e).__name__)
            if sig not in self._errors_logged:
                self._errors_logged.add(sig)
                log.exception("%s: handler for %s failed (counted; further ones only counted): %s",
                              self.service, what, e)
        finally:
            if cpu:
                cpu.switch(prev)

    def report_progress(self, done: float) -> bool:
        """Tell the stack this node has finished every input stamped ≤ `done` (lockstep); True when a report
        went out (at most one per stack.sync_period of sim time)."""
        if not (self.lockstep and self._progress.advance(done)):
            return False
        # the samples of batch topics stamped ≤ done, in batches that carry this report too
        self.bus.flush(progress=self._progress.done)
        msg = M.Progress(M.Header(self._progress.done, 0, "world"), self.service, self.bus.last_seqs())
        cpu = self.cpu
        prev = cpu.switch("codec") if cpu else ""
        payload, enc = M.encode(msg)
        if cpu:
            cpu.switch("zenoh")
        self.bus.publish_raw(self._progress_key, payload, enc, latched=True)
        if cpu:
            cpu.switch(prev)
        return True

    def wait(self, timeout: float) -> None:
        """Sleep until something arrives or `timeout` wall seconds pass."""
        # a report left waiting (see _apply_reports) came before its data, and polled data wakes nobody: look again soon
        if self._producers.reports_pending():
            timeout = min(timeout, 0.002)
        if self.lockstep:
            # only the producer that limits the watermark can let this node go on: the others' reports wait in
            # the inbox for the next wake-up instead of waking it (docs/architecture.md, "Time and lockstep")
            limiter = self._producers.waiting_on()
            quiet = self._quiet.get(limiter)
            if quiet is None:
                quiet = self._quiet[limiter] = frozenset(
                    k for n, k in self._report_keys.items() if n != limiter and n in self._upstreams)
            self._inbox.quiet = quiet
        cpu = self.cpu
        prev = cpu.switch("wake") if cpu else ""
        self.counters["wakeups" if self._inbox.wait(timeout) else "timeouts"] += 1
        if cpu:
            cpu.switch(prev)

    def spin_once(self, timeout: float = 0.05) -> int:
        self._inbox.woken.clear()
        self.pump()
        w = self.watermark()
        n = self.process_until(w)
        # Nothing left below W: every output of stamp ≤ W is out, so W is this node's progress. W = -inf (a
        # producer has not reported yet) claims nothing; W = +inf (nothing limits this node) is the newest stamp.
        done = self._queue.latest_stamp if w == math.inf else w
        self.report_progress(done)
        if n == 0:
            self._check_stall()
            self.wait(timeout)
        return n

    def _check_stall(self) -> None:
        if not self.lockstep:
            return
        for gone in self._producers.given_up():
            if gone not in self._given_up:
                self._given_up.add(gone)
                log.warning("%s: %s has been gone for %.0f s: going on without it", self.service, gone,
                            self._producers.restart_wait)
        name = self._producers.waiting_on()
        up = self._upstreams.get(name)
        idle = self._stall.check(up, time.monotonic())
        if idle is None:
            return
        if up.progress < 0:  # it has not reported yet (a producer starts at -inf, a feedback edge at -delay)
            state = "up, still starting" if name in self._producers.alive else "not up yet"
            log.warning("%s: waiting for %s, which has not reported any progress yet (%s), for %.1f s",
                        self.service, name, state, idle)
        else:
            log.warning("%s: waiting for %s: no progress past t=%.3f for %.1f s", self.service, name,
                        up.progress, idle)

    # --- lifecycle ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Announce the service (liveliness token) and start the 1 Hz heartbeat."""
        self.bus.declare_alive()
        self._heartbeat.start()

    def wait_alive(self, services: list[str], timeout: float) -> list[str]:
        """Wait until every service in `services` is alive; returns the ones still missing."""
        deadline = time.monotonic() + timeout
        while not self._stop.is_set():
            self.pump()
            missing = [s for s in services if s not in self._producers.alive]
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
        self._inbox.wake()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def heartbeat(self) -> M.Heartbeat:
        counters = dict(self.counters)
        if self.cpu is not None:
            counters.update(self.cpu.counters())
        if self.lockstep:
            w = self.watermark()
            counters["watermark"] = w if math.isfinite(w) else -1.0
            counters["waiting_on"] = self.waiting_on()
            counters["queued"] = self._queue.messages_queued()
        last = last_stamp(self._progress.done, self.now, self._queue.latest_stamp)
        return heartbeat_message(self.service, os.getpid(), self.now, time.monotonic() - self._started, last,
                                 self.bus.msgs_in, self.bus.msgs_out, self.bus.decode_errors, counters)

    def _publish_heartbeat(self) -> None:
        payload, enc = M.encode(self.heartbeat())
        self.bus.publish_raw(self.keys.heartbeat(self.service), payload, enc)

    def close(self) -> None:
        self.stop()
        self._heartbeat.join(2.0)
        with contextlib.suppress(Exception):  # the last samples of batch topics (the session may be gone)
            self.bus.flush()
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


class Controller(Protocol):
    """A service that steps on a clock of its own and can take over from an earlier run of itself."""

    def on_tick(self, stamp: float) -> None: ...

    def resume_from_stack(self) -> Any: ...


def start_control_loop(node: Node, controller: Controller, period: float) -> Controller:
    """The end of a controller service's setup (flight, mission, navigation): its on_tick every `period` s of
    sim time, then, if this process is a restart, its state taken over from what the stack kept of the earlier
    run. Returns the controller (run_service's state)."""
    node.timer(period, controller.on_tick)
    controller.resume_from_stack()
    return controller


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
        with profiled(service):  # QUADSCOUT_PROFILE=prefix: a cProfile of the loop (common/profiling.py)
            if loop is None:
                node.run()
            else:
                loop(node, state)
        finish = getattr(state, "on_shutdown", None)
        if finish is not None:
            finish()
    return 0
