"""The event queue alone (common/events.py): messages as plain objects, a decoder that passes them through."""

from __future__ import annotations

import math
from collections import defaultdict
from types import SimpleNamespace

import pytest

from quadscout.common.events import EventQueue, Subscription
from quadscout.common.lockstep import Upstream


def msg(stamp: float, seq: int = 0, value: object = None) -> SimpleNamespace:
    return SimpleNamespace(header=SimpleNamespace(stamp=stamp, seq=seq), value=value)


class Harness:
    """A queue whose 'payloads' are the messages themselves (None: a bad one), and a log of the handlers run."""

    def __init__(self, lockstep: bool = True, upstreams: dict | None = None) -> None:
        self.counters: dict = defaultdict(int)
        self.msgs_in: dict = defaultdict(int)
        self.late: list = []
        self.ran: list = []
        self.upstreams = upstreams if upstreams is not None else {}
        self.q = EventQueue(lockstep, self.upstreams, lambda key, payload, enc, cls: payload, self.msgs_in,
                            self.counters, lambda sub, stamp: self.late.append((sub.topic, stamp)))
        self.subs: list[Subscription] = []

    def subscribe(self, topic: str, producer: str | None = None, latest_only: bool = False) -> Subscription:
        s = Subscription(len(self.subs), topic, "k/" + topic, None,
                         lambda m, topic=topic: self.ran.append((topic, m.value)), producer, latest_only)
        self.subs.append(s)
        return s

    def timer(self, period: float) -> None:
        self.q.add_timer(period, lambda stamp: self.ran.append(("timer", stamp)))

    def run(self, horizon: float) -> list:
        """Handlers run up to `horizon`, with the sim time each ran at."""
        self.ran.clear()
        out: list = []

        def call(now: float, handler, arg, what: str) -> None:
            handler(arg)
            out.append((now, *self.ran.pop()))

        self.q.process_until(horizon, call)
        return out


def test_in_lockstep_messages_go_by_release_then_data_before_timer_then_subscription_then_arrival() -> None:
    h = Harness(upstreams={"mapper": Upstream("mapper", 0.15, 0.0)})
    pose, scan = h.subscribe("slam/pose", "mapper"), h.subscribe("sensor/scan")
    h.timer(0.1)
    h.q.take(scan, msg(0.2, value="scan 0.2"), "")
    h.q.take(pose, msg(0.05, value="pose 0.05"), "")  # released at 0.2: with the scan, after it
    h.q.take(scan, msg(0.1, value="scan 0.1"), "")
    h.q.take(scan, msg(0.1, value="scan 0.1 again"), "")
    assert h.run(0.2) == [
        (0.0, "timer", 0.0),
        (0.1, "sensor/scan", "scan 0.1"),
        (0.1, "sensor/scan", "scan 0.1 again"),
        (0.1, "timer", 0.1),
        (0.2, "slam/pose", "pose 0.05"),
        (0.2, "sensor/scan", "scan 0.2"),
        (0.2, "timer", 0.2),
    ]
    assert h.msgs_in == {"slam/pose": 1, "sensor/scan": 3}
    assert h.q.messages_queued() == 0 and h.q.handled == 0.2


def test_a_bad_payload_is_dropped_and_nothing_is_released_past_the_horizon() -> None:
    h = Harness()
    s = h.subscribe("sensor/sonar")
    h.q.take(s, None, "")  # the decoder said no (and counted it)
    h.q.take(s, msg(1.0, seq=7, value=1), "")
    assert h.msgs_in == {"sensor/sonar": 1} and s.last_seq == 7
    assert h.run(0.999) == [] and h.q.messages_queued() == 1
    assert h.run(1.0) == [(1.0, "sensor/sonar", 1)]


def test_timers_wait_for_the_newest_stamp_seen() -> None:
    h = Harness()
    h.timer(0.5)
    assert h.run(10.0) == []  # no stamp seen yet: a timer does not run ahead of time
    h.q.saw_stamp(1.0)
    assert [r[0] for r in h.run(10.0)] == [0.0, 0.5, 1.0]


def test_a_message_behind_what_was_handled_is_counted_late_and_still_handled() -> None:
    h = Harness()
    s = h.subscribe("sensor/imu")
    h.run(2.0)
    h.q.take(s, msg(1.5, value="old"), "")
    assert h.counters["late_messages"] == 1 and h.late == [("sensor/imu", 1.5)]
    assert h.run(2.0) == [(1.5, "sensor/imu", "old")]


def test_untracking_a_producer_drops_the_delay_of_its_later_messages() -> None:
    h = Harness(upstreams={"flight": Upstream("flight", 0.15, 0.0)})
    s = h.subscribe("cmd/vel", "flight")
    h.q.take(s, msg(1.0, value="delayed"), "")
    del h.upstreams["flight"]  # the dict is shared with the node's, not copied
    h.q.take(s, msg(1.0, value="at once"), "")
    assert h.run(1.0) == [(1.0, "cmd/vel", "at once")]
    assert h.run(1.15) == [(1.15, "cmd/vel", "delayed")]


def test_free_running_handles_in_arrival_order_and_keeps_only_the_newest_of_a_latest_only_topic() -> None:
    h = Harness(lockstep=False)
    scan, cmd = h.subscribe("sensor/scan", latest_only=True), h.subscribe("cmd/arm")
    h.q.take(scan, msg(5.0, value="scan 1"), "")
    h.q.take(cmd, msg(9.0, value="arm"), "")
    h.q.take(scan, msg(4.0, value="scan 2"), "")  # stamps do not order anything without lockstep
    assert h.run(math.inf) == [(9.0, "cmd/arm", "arm"), (4.0, "sensor/scan", "scan 2")]  # now = the stamp
    assert h.counters["dropped_stale"] == 1


def test_a_node_joining_a_running_stack_starts_its_timers_at_the_next_tick() -> None:
    h = Harness()
    h.timer(0.25)
    h.timer(1.0)
    h.q.saw_stamp(10.1)  # the first stamp it sees: the stack has been running for 10 s
    assert h.run(10.6) == []  # timers go no further than the newest stamp
    h.q.saw_stamp(11.0)
    assert [r[0] for r in h.run(11.0)] == [10.25, 10.5, 10.75, 11.0, 11.0]  # no tick before 10.1 replayed


@pytest.mark.parametrize("at", [0.0, 0.5, 1.0])
def test_a_normal_start_replays_every_tick_from_zero(at: float) -> None:
    h = Harness()
    h.timer(0.5)
    h.q.saw_stamp(at)
    assert [r[0] for r in h.run(at)] == [k * 0.5 for k in range(int(at / 0.5) + 1)]
