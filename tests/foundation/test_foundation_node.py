"""The lockstep runtime, in one process: a router session and two nodes on a free port."""

from __future__ import annotations

import itertools
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import load_config
from quadscout.common.node import Node, edge_delay

from ..conftest import REPO, drive_sim, free_port


@pytest.fixture
def stack(tmp_path: Path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    cfg_path = tmp_path / "stack.toml"
    cfg_path.write_text(
        "[stack]\nservices = ['sim', 'flight']\nlockstep = true\nlockstep_delay = 0.02\nsync_period = 0.005\n"
        f"[zenoh]\nconnect = ['{ep}']\nrouter_listen = ['{ep}']\n")
    cfg = load_config(cfg_path, check_services=False)
    router = zenoh.open(zenoh_config(cfg.zenoh, mode="router", connect=[], listen=[ep]))
    yield cfg
    router.close()


def run_sim(node: Node, until: float, applied: list, dt: float = 0.005, deadline: float = 20.0) -> None:
    """A minimal time source: publishes Truth(x = t) every dt, applies cmd/vel as they are released."""
    node.subscribe(K.CMD_VEL, lambda m: applied.append((round(node.now, 6), m.vx)))
    node.start()
    assert node.wait_alive(["flight"], 10.0) == []
    def publish(t: float) -> None:
        node.process_until(t)  # the commands released by now act before the step to t
        node.now = t
        node.publish(K.SIM_TRUTH, M.Truth(node.header(), np.array([t, 0.0, 0.0])))
        node.report_progress(t)

    drive_sim(node, until, dt, publish, deadline)


def run_flight(node: Node, stop: threading.Event, seen: list) -> None:
    last = {"x": None}

    def on_truth(m: M.Truth) -> None:
        last["x"] = float(m.position[0])
        seen.append(round(m.header.stamp, 6))

    def tick(stamp: float) -> None:
        node.publish(K.CMD_VEL, M.VelocityCommand(node.header("body"), last["x"], 0.0, 0.0, 0.0))

    node.subscribe(K.SIM_TRUTH, on_truth)
    node.timer(0.02, tick)
    node.start()
    while not stop.is_set():
        node.spin_once(0.02)


def fly(cfg, until: float = 1.0) -> list:
    applied: list = []
    seen: list = []
    stop = threading.Event()
    flight = Node("flight", cfg)
    th = threading.Thread(target=run_flight, args=(flight, stop, seen), daemon=True)
    th.start()
    sim = Node("sim", cfg)
    sim.track("flight", wait_when_dead=True)
    try:
        run_sim(sim, until, applied)
    finally:
        stop.set()
        th.join(5.0)
        sim.close()
        flight.close()
    assert seen == sorted(seen)
    return applied


def test_lockstep_applies_every_command_at_its_stamp_plus_the_delay(stack) -> None:
    applied = fly(stack, until=1.0)
    # a command computed at tick t saw the truth of stamp t (data before timers) and acts at t + 0.02
    ticks = [round(0.02 * k, 6) for k in range(0, 50)]
    assert [a for a, _ in applied] == [round(t + 0.02, 6) for t in ticks]
    assert [v for _, v in applied] == pytest.approx(ticks)


def test_lockstep_is_repeatable(stack) -> None:
    assert fly(stack, 0.5) == fly(stack, 0.5)


def wait_until_subscribed(session: zenoh.Session, *keys: str, timeout: float = 30.0) -> None:
    """Return once the router has told `session` of a subscriber on every key (publishers' matching status):
    samples put before that are lost, and under load it can take longer than any fixed sleep."""
    end = time.monotonic() + timeout
    for key in keys:
        pub = session.declare_publisher(key)
        try:
            while not pub.matching_status.matching:
                assert time.monotonic() < end, f"no subscriber on {key} reached the publisher in {timeout} s"
                time.sleep(0.05)
        finally:
            pub.undeclare()


def test_bad_payloads_and_failing_handlers_are_counted_not_fatal(stack) -> None:
    cfg = stack
    node = Node("flight", cfg)
    got = []

    def handler(m: M.Range) -> None:
        if m.range < 0:
            raise ValueError("negative range")
        got.append(m.range)

    node.subscribe(K.SENSOR_SONAR, handler)
    node.start()
    pub = zenoh.open(zenoh_config(cfg.zenoh))
    key = node.keys.data(K.SENSOR_SONAR)
    wait_until_subscribed(pub, key)
    probe = pub.declare_publisher(key)
    good, enc = M.encode(M.Range(M.Header(0.0), 1.0, 0.1, 3.0, 0.5))
    neg, _ = M.encode(M.Range(M.Header(0.0), -1.0, 0.1, 3.0, 0.5))
    for payload, e in [(b"\xc1garbage", enc), (msgpack.packb({"range": 1}), enc), (neg, enc), (good, enc),
                       (good, "application/json")]:
        probe.put(payload, encoding=zenoh.Encoding(e))
    # Wait until all five samples are in (decoded or dropped), not for the first good one: the last, bad,
    # sample may arrive after it and would not be counted yet.
    end = time.monotonic() + 30.0
    while time.monotonic() < end and node.bus.msgs_in[K.SENSOR_SONAR] + node.bus.decode_errors[key] < 5:
        node.spin_once(0.05)
    hb = node.heartbeat()
    probe.undeclare()
    pub.close()
    node.close()
    assert got == [1.0]
    assert hb.decode_errors[key] == 3
    assert hb.counters["handler_errors"] == 1


def test_a_watched_service_holds_the_watermark_only_while_it_is_gone(stack) -> None:
    """watch(): no progress reports taken, but a service that came up and died stops the node (a restart)."""
    sim = Node("sim", stack)
    flight = Node("flight", stack)
    try:
        sim.watch("flight")
        assert "flight" not in sim._upstreams  # costs no progress messages

        def settle(pred, timeout: float = 5.0) -> bool:
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                sim.pump()
                if pred():
                    return True
                time.sleep(0.02)
            return False

        assert sim.watermark() == float("inf")  # nothing tracked, nobody gone
        flight.start()
        assert settle(lambda: "flight" in sim.alive())
        sim.process_until(1.5)
        assert sim.watermark() == float("inf") and sim.waiting_on() == ""
        flight.close()
        assert settle(lambda: "flight" not in sim.alive())
        assert sim.watermark() == 1.5  # held at what it has already handled
        assert sim.waiting_on() == "flight"
        sim.untrack("flight")  # on_stall = "go_on"
        assert sim.watermark() == float("inf")
    finally:
        sim.close()
        flight.close()


def test_data_that_comes_after_its_progress_report_is_taken_at_once(stack) -> None:
    """A tracked producer's data is polled, not called back: when its report came first, the node looks again
    within milliseconds instead of sleeping until the next report (which, at the end of a run, never comes)."""
    node = Node("flight", stack)
    handled: list[float] = []
    node.subscribe(K.SIM_COLLISION, lambda m: handled.append(time.monotonic()))
    node.start()
    pub = zenoh.open(zenoh_config(stack.zenoh))
    try:
        wait_until_subscribed(pub, node.keys.progress("sim"), node.keys.data(K.SIM_COLLISION))
        report, enc = M.encode(M.Progress(M.Header(0.1), "sim", {K.SIM_COLLISION: 1}))
        pub.put(node.keys.progress("sim"), report, encoding=zenoh.Encoding(enc))
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            node.spin_once(1.0)
        assert handled == []  # announced, not yet arrived
        hit, enc = M.encode(M.Collision(M.Header(0.1, 1), np.array([1.0, 0.0, 0.5]), "wall 3", 0.4, 1))
        sent = time.monotonic()
        pub.put(node.keys.data(K.SIM_COLLISION), hit, encoding=zenoh.Encoding(enc))
        end = time.monotonic() + 3.0
        while not handled and time.monotonic() < end:
            node.spin_once(1.0)
        assert handled, "the collision message was never handled"
        # not the 1 s the loop would sleep without a wake-up (typically a few ms; the margin is for a loaded
        # machine, where a woken thread can wait hundreds of ms for a core)
        assert handled[0] - sent < 0.8
        assert node.watermark() == 0.1
    finally:
        pub.close()
        node.close()


def test_a_batch_carries_its_producers_report_and_sync_is_not_taken(stack) -> None:
    """sim/truth's batches carry the sim's report: a node taking them handles them without sync/sim, which it
    does not subscribe to (a report there changes nothing)."""
    node = Node("sensors", stack)
    handled: list[float] = []
    node.subscribe(K.SIM_TRUTH, lambda m: handled.append(m.header.stamp))
    node.start()
    pub = zenoh.open(zenoh_config(stack.zenoh))
    try:
        time.sleep(0.3)
        report, enc = M.encode(M.Progress(M.Header(0.2), "sim", {}))
        pub.put(node.keys.progress("sim"), report, encoding=zenoh.Encoding(enc))
        batch = M.TruthBatch.of([M.Truth(M.Header(t), np.array([t, 0.0, 0.0])) for t in (0.095, 0.1)])
        batch.header.seq, batch.progress, batch.seqs = 1, 0.1, {K.SIM_TRUTH: 1}
        payload, enc = M.encode(batch)
        pub.put(node.keys.data(K.SIM_TRUTH), payload, encoding=zenoh.Encoding(enc))
        end = time.monotonic() + 3.0
        while len(handled) < 2 and time.monotonic() < end:
            node.spin_once(0.1)
        assert handled == [0.095, 0.1]
        assert node.watermark() == 0.1  # the batch's report, not sync/sim's 0.2
    finally:
        pub.close()
        node.close()


def test_the_default_order_puts_one_feedback_edge_on_the_control_loop() -> None:
    """A navigator's velocity of stamp t is flown by flight at t and acts at t + delay (one feedback edge,
    flight -> sim); the mapper, the heaviest service, feeds the loop only through feedback edges."""
    st = load_config(REPO / "configs" / "default.toml", check_services=False).stack
    d = st.lockstep_delay
    loop = ["sim", "sensors", "estimator", "navigation", "flight", "sim"]
    delays = [edge_delay(st, consumer, producer) for producer, consumer in itertools.pairwise(loop)]
    assert delays == [0.0, 0.0, 0.0, 0.0, d]
    assert edge_delay(st, "flight", "estimator") == 0.0  # flight commands from the state of its own stamp
    for consumer in ("estimator", "navigation"):  # slam/pose, map/grid
        assert edge_delay(st, consumer, "mapper") == d
    assert edge_delay(st, "mapper", "estimator") == 0.0  # a scan's prior is the pose of its own stamp
    assert edge_delay(st, "flight", "mission") == d and edge_delay(st, "navigation", "flight") == d
    assert edge_delay(st, "sim", "metrics") == st.lag["metrics"]


def test_wait_subscribed_returns_once_a_subscriber_is_routed_to(stack) -> None:
    producer, consumer = Node("sim", stack), Node("flight", stack)
    try:
        t0 = time.monotonic()
        assert producer.bus.wait_subscribed([K.SIM_TRUTH], 0.3) == [K.SIM_TRUTH]  # nobody takes it yet
        assert time.monotonic() - t0 < 5.0
        got = []
        consumer.bus.subscribe_raw(K.Keys("uav1").data(K.SIM_TRUTH), lambda *sample: got.append(sample))
        assert producer.bus.wait_subscribed([K.SIM_TRUTH], 10.0) == []
        producer.publish(K.SIM_TRUTH, M.Truth(producer.header(), np.zeros(3)))
        producer.report_progress(0.0)  # in lockstep a sample goes out with the next progress report
        end = time.monotonic() + 10.0
        while not got and time.monotonic() < end:
            time.sleep(0.01)
        assert got  # the first message after it returned arrives
    finally:
        consumer.close()
        producer.close()
