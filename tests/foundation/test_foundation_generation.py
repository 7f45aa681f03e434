"""A restarted service's message seqs continue above its earlier run's (common/bus.py), and the supervisor's
retained copies answer for a publisher that is gone (quadscout/retained.py)."""

from __future__ import annotations

import time

import msgpack
import zenoh

from quadscout.common import bus
from quadscout.common import messages as M
from quadscout.common.bus import Bus, zenoh_config
from quadscout.common.config import ZenohParams
from quadscout.retained import RetainedStore

from ..conftest import free_port


class _Session:
    def declare_publisher(self, key, **kw):
        return type("P", (), {"put": lambda self, payload: None})()


def test_seqs_continue_above_the_earlier_runs(monkeypatch) -> None:
    monkeypatch.delenv(bus.GENERATION_ENV, raising=False)
    first = Bus("flight", "uav1", _Session())
    first.publish("cmd/vel", M.VelocityCommand())
    assert first.last_seqs() == {"cmd/vel": 1}  # a first start numbers from 1, as always
    monkeypatch.setenv(bus.GENERATION_ENV, "2")
    again = Bus("flight", "uav1", _Session())
    again.publish("cmd/vel", M.VelocityCommand())
    assert again.last_seqs()["cmd/vel"] == 2 * bus.SEQ_GENERATION + 1
    monkeypatch.setenv(bus.GENERATION_ENV, "junk")
    assert bus.generation() == 0


def test_stamp_and_seq_rank_answers() -> None:
    p, _ = M.encode(M.MissionStatus(M.Header(3.5, 7, "world"), "Exploring"))
    assert bus.stamp_and_seq(p) == (3.5, 7)
    assert bus.stamp_and_seq(b"\xc1") == (float("-inf"), -1)
    assert bus.stamp_and_seq(msgpack.packb({"header": {"stamp": "x"}})) == (float("-inf"), -1)


def test_the_retained_copy_outlives_its_publisher_and_the_newest_answer_wins() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    z = ZenohParams(connect=[ep])
    router = zenoh.open(zenoh_config(z, mode="router", connect=[], listen=[ep]))
    store = RetainedStore(router, "uav1")
    key = "quadscout/uav1/mission/status"
    try:
        pub_session = zenoh.open(zenoh_config(z, mode="client"))
        publisher = Bus("mission", "uav1", pub_session)
        time.sleep(0.3)
        for stamp in (1.0, 2.0, 3.0):
            publisher.publish("mission/status", M.MissionStatus(M.Header(stamp), "Exploring"), latched=True)
        deadline = time.monotonic() + 5
        while key not in store.stored_keys() and time.monotonic() < deadline:
            time.sleep(0.05)
        reader = Bus("navigation", "uav1", zenoh.open(zenoh_config(z, mode="client")))
        # both answer (the publisher's latch and the store): one value, the newest
        got = reader.latest(key)
        assert [M.decode(k, p, e).header.stamp for k, p, e in got] == [3.0]
        publisher.close()  # the publisher is gone (a SIGKILL): the store still answers
        time.sleep(0.3)
        got = reader.latest(key)
        assert len(got) == 1 and M.decode(*got[0]).header.stamp == 3.0
        assert reader.latest("quadscout/uav1/nav/status") == []
        seen: list[float] = []
        reader.subscribe_raw(key, lambda k, p, e: seen.append(M.decode(k, p, e).header.stamp), latched=True)
        deadline = time.monotonic() + 5
        while not seen and time.monotonic() < deadline:
            time.sleep(0.05)
        assert seen == [3.0]
        reader.close()
    finally:
        store.close()
        router.close()
