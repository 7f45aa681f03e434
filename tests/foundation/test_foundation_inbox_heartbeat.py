"""The node's small parts alone: the inbox hand-off, the heartbeat thread and message, the profiler switch."""

from __future__ import annotations

import math
import pstats
import threading
import time
from pathlib import Path

from quadscout.common.heartbeat import HeartbeatThread, heartbeat_message, last_stamp
from quadscout.common.inbox import LIVELINESS, Inbox
from quadscout.common.profiling import profiled


def test_the_inbox_keeps_arrival_order_across_samples_and_liveliness_and_wakes_the_loop() -> None:
    inbox = Inbox()
    inbox.on_sample("a", b"1", "enc")
    inbox.on_liveliness("mapper", False)
    inbox.on_sample("b", b"2", "enc")
    assert len(inbox) == 3 and inbox.woken.is_set()
    assert inbox.take() == [("a", b"1", "enc"), (LIVELINESS, "mapper", False), ("b", b"2", "enc")]
    assert inbox.take() == [] and len(inbox) == 0


def test_the_inbox_wait_returns_on_arrival_from_another_thread_and_times_out_otherwise() -> None:
    inbox = Inbox()
    t0 = time.monotonic()
    inbox.wait(0.05)
    assert time.monotonic() - t0 >= 0.04
    threading.Timer(0.05, inbox.on_sample, ("k", b"", "")).start()
    t0 = time.monotonic()
    inbox.wait(5.0)
    assert time.monotonic() - t0 < 2.0 and len(inbox) == 1
    assert not inbox.woken.is_set()  # cleared by the wait: the next wait sleeps again
    inbox.wake()
    t0 = time.monotonic()
    inbox.wait(5.0)  # something is queued: no sleep at all
    assert time.monotonic() - t0 < 1.0


def test_the_heartbeat_thread_beats_until_stopped_and_survives_a_failing_beat() -> None:
    stop = threading.Event()
    beats: list[float] = []

    def beat() -> None:
        beats.append(time.monotonic())
        if len(beats) == 1:
            raise RuntimeError("the bus is closing")

    hb = HeartbeatThread(beat, stop, period=0.02)
    hb.start()
    end = time.monotonic() + 5.0
    while len(beats) < 3 and time.monotonic() < end:
        time.sleep(0.01)
    stop.set()
    hb.join(2.0)
    n = len(beats)
    assert n >= 3  # it went on after the failure
    time.sleep(0.1)
    assert len(beats) == n  # and stopped


def test_the_heartbeat_reports_progress_else_the_stamp_being_handled() -> None:
    assert last_stamp(4.5, 4.6, 4.7) == 4.5
    assert last_stamp(-math.inf, 3.0, 3.0) == 3.0
    assert last_stamp(-math.inf, 0.0, 0.0) == 0.0  # has seen t = 0
    assert math.isnan(last_stamp(-math.inf, 0.0, -math.inf))  # has seen nothing
    hb = heartbeat_message("flight", 42, 1.5, 10.0, 1.25, {"sim/truth": 3}, {"cmd/vel": 2}, {"k": 1},
                           {"handler_errors": 1, "watermark": 1.5, "waiting_on": "sim"})
    assert (hb.service, hb.pid, hb.header.stamp, hb.uptime, hb.last_stamp) == ("flight", 42, 1.5, 10.0, 1.25)
    assert hb.msgs_in == {"sim/truth": 3} and hb.msgs_out == {"cmd/vel": 2} and hb.decode_errors == {"k": 1}
    assert hb.counters == {"handler_errors": 1, "watermark": 1.5, "waiting_on": "sim"}


def test_profiling_is_off_unless_asked_and_writes_one_file_per_service(tmp_path: Path) -> None:
    with profiled("mapper", env={}):
        sum(range(1000))
    assert list(tmp_path.iterdir()) == []
    prefix = tmp_path / "run"
    with profiled("mapper", env={"QUADSCOUT_PROFILE": str(prefix)}):
        sorted(range(1000), key=lambda i: -i)
    stats = pstats.Stats(str(tmp_path / "run_mapper.prof"))
    assert any("sorted" in name for _, _, name in stats.stats)  # the block's own calls were profiled
