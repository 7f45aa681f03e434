"""The lockstep bookkeeping alone (common/lockstep.py): no Zenoh, no threads, wall times given by hand."""

from __future__ import annotations

import math
from types import SimpleNamespace

from quadscout.common.lockstep import ProgressReports, StallWatch, Upstream, Upstreams


def sub(topic: str, producer: str, last_seq: int = 0) -> SimpleNamespace:
    return SimpleNamespace(topic=topic, producer=producer, last_seq=last_seq)


def test_a_producer_not_yet_reported_holds_a_synchronous_edge_before_zero_and_a_delayed_one_at_zero() -> None:
    ups = Upstreams()
    sync, delayed = ups.joining("sensors", 0.0, False), ups.joining("flight", 0.15, False)
    assert sync.limit() == -math.inf  # nothing of it may be handled until it reports
    assert delayed.limit() == 0.0  # it has nothing stamped before the start: the node may reach t = 0
    ups.add(sync)
    ups.add(delayed)
    assert ups.watermark(-math.inf) == -math.inf and ups.waiting_on() == "sensors"


def test_the_watermark_is_the_smallest_progress_plus_delay_of_those_that_hold() -> None:
    ups = Upstreams()
    ups.add(Upstream("sensors", 0.0, 2.0))
    ups.add(Upstream("mapper", 0.15, 1.9))
    assert ups.watermark(0.0) == 2.0 and ups.waiting_on() == "sensors"
    ups.tracked["sensors"].progress = 2.1
    assert ups.watermark(0.0) == 2.05 and ups.waiting_on() == "mapper"  # 1.9 + 0.15 on the 1 ns grid


def test_a_dead_producer_stops_holding_unless_waited_for_when_dead() -> None:
    ups = Upstreams()
    ups.add(Upstream("mapper", 0.15, 1.0))
    ups.add(Upstream("flight", 0.15, 5.0, wait_when_dead=True))
    assert ups.watermark(0.0) == 1.15  # not yet come up: it may still be starting, so it holds
    assert ups.set_alive("mapper", True, wall=10.0) is ups.tracked["mapper"]
    assert ups.tracked["mapper"].last_change == 10.0
    ups.set_alive("mapper", False, wall=11.0)
    assert ups.watermark(0.0) == 5.15 and ups.waiting_on() == "flight"
    ups.set_alive("flight", True, wall=11.0)
    ups.set_alive("flight", False, wall=12.0)
    assert ups.watermark(0.0) == 5.15  # still held by flight: it is waited for even when dead
    assert ups.set_alive("navigation", True, wall=12.0) is None  # not tracked: only remembered as alive
    assert ups.alive == {"navigation"}


def test_a_watched_service_holds_the_watermark_at_what_was_handled_only_while_gone() -> None:
    ups = Upstreams()
    ups.watch("mapper")
    assert ups.watermark(3.0) == math.inf and ups.waiting_on() == ""  # never came up: nothing to hold
    ups.set_alive("mapper", True, 0.0)
    assert ups.watermark(3.0) == math.inf
    ups.set_alive("mapper", False, 1.0)
    assert ups.watermark(3.0) == 3.0 and ups.waiting_on() == "mapper"
    assert ups.watermark(-math.inf) == -math.inf
    ups.untrack("mapper")
    assert ups.watermark(3.0) == math.inf
    ups.add(Upstream("flight", 0.15, 0.0))
    ups.watch("flight")  # tracked already: its reports bound the node, watching adds nothing
    assert ups.watched == set()


def test_a_report_waits_for_the_messages_it_announces_then_is_forced_after_the_wait() -> None:
    ups = Upstreams()
    ups.add(Upstream("sensors", 0.0, -math.inf))
    scan = sub("sensor/scan", "sensors", last_seq=3)
    ups.on_report("sensors", 0.5, {"sensor/scan": 4}, wall=100.0)
    ups.on_report("nobody", 0.5, {}, wall=100.0)  # an untracked service's report is ignored
    assert ups.reports_pending()
    assert ups.apply_reports([scan], wall=100.5, wait=1.0) == []
    assert ups.tracked["sensors"].progress == -math.inf  # scan #4 has not arrived
    scan.last_seq = 4
    assert ups.apply_reports([scan], wall=100.6, wait=1.0) == []
    assert ups.tracked["sensors"].progress == 0.5 and ups.tracked["sensors"].last_change == 100.6
    assert not ups.reports_pending()
    ups.on_report("sensors", 0.55, {"sensor/scan": 9}, wall=101.0)
    ups.on_report("sensors", 0.6, {"sensor/scan": 4}, wall=101.0)  # behind the first: applied in order
    assert ups.apply_reports([scan], wall=101.5, wait=1.0) == []
    forced = ups.apply_reports([scan], wall=102.5, wait=1.0)
    assert [(up.name, stamp, [s.topic for s in missing]) for up, stamp, _, missing in forced] == [
        ("sensors", 0.55, ["sensor/scan"])]
    assert ups.tracked["sensors"].progress == 0.6


def test_progress_never_goes_back_and_lands_on_the_grid() -> None:
    ups = Upstreams()
    ups.add(Upstream("sim", 0.0, 1.0))
    ups.on_report("sim", 0.5, {}, wall=0.0)
    ups.on_report("sim", math.nextafter(2.0, 0.0), {}, wall=0.0)
    ups.apply_reports([], wall=0.0, wait=1.0)
    assert ups.tracked["sim"].progress == 2.0


def test_progress_reports_go_out_once_per_sync_period_and_never_backwards() -> None:
    pr = ProgressReports(0.05)
    assert not pr.advance(-math.inf) and not pr.advance(math.inf)  # claims nothing / nothing to claim
    assert pr.advance(0.0)  # the first one always
    sent = [t for t in (0.01, 0.02, 0.05, 0.06, 0.03, 0.1, 0.1, 0.149999999999, 0.15) if pr.advance(t)]
    assert sent == [0.05, 0.1, 0.149999999999]  # on the grid that is 0.15, so the 0.15 after it is no news
    assert pr.done == 0.15 and pr.reported == 0.15
    every = ProgressReports(0.0)
    assert [t for t in (0.01, 0.02, 0.02, 0.015, 0.03) if every.advance(t)] == [0.01, 0.02, 0.03]


def test_a_stall_is_said_once_and_again_only_after_the_producer_moved() -> None:
    watch = StallWatch(10.0)
    up = Upstream("mapper", 0.15, 1.0, last_change=100.0)
    assert watch.check(None, 200.0) is None  # nobody waited on
    assert watch.check(up, 105.0) is None
    assert watch.check(up, 111.0) == 11.0
    assert watch.check(up, 130.0) is None  # said already
    up.last_change = 130.0
    assert watch.check(up, 131.0) is None
    assert watch.check(up, 141.5) == 11.5


def test_a_dead_producer_holds_its_consumers_while_it_is_restarted_then_no_longer() -> None:
    ups = Upstreams(restart_wait=30.0)
    ups.add(Upstream("sensors", 0.0, 4.0))
    ups.add(Upstream("mapper", 0.15, 9.0))
    ups.set_alive("sensors", True, wall=0.0)
    ups.set_alive("mapper", True, wall=0.0)
    ups.set_alive("sensors", False, wall=100.0)  # SIGKILLed: the supervisor restarts it
    assert ups.watermark(0.0, wall=101.0) == 4.0 and ups.waiting_on(wall=101.0) == "sensors"
    assert ups.given_up(wall=129.0) == []
    ups.set_alive("sensors", True, wall=103.0)  # back: its reports move the node on
    ups.tracked["sensors"].progress = 4.5
    assert ups.watermark(0.0, wall=104.0) == 4.5
    ups.set_alive("sensors", False, wall=200.0)  # dead for good: after restart_wait the node goes on
    assert ups.watermark(0.0, wall=229.0) == 4.5
    assert ups.given_up(wall=231.0) == ["sensors"]
    assert ups.watermark(0.0, wall=231.0) == 9.15 and ups.waiting_on(wall=231.0) == "mapper"
