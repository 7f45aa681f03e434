"""Benchmark: the lockstep runtime's own CPU cost per message (common/node.py), without Zenoh.

    python benchmarks/node.py [--seconds 200] [--repeats 5]

The node runs on an in-process stand-in for the Zenoh session, so what is timed is the node alone: taking a
sample in (the Zenoh callback or the polled queue), decoding it, ordering it by release stamp, the watermark,
the handler call, progress reports. Two roles, as in the stack:

- `flight`: a consumer in lockstep. Per 5 ms of sim time: one sim/truth batch of one state, carrying the
  sim's progress report (as batches do); spin_once; a 50 Hz timer publishes cmd/vel.
- `sim`: the time source. Per step: pump, watermark, process_until, publish sim/truth, report_progress, with
  flight's cmd/vel (delayed edge) coming back at 50 Hz.

Reported: CPU µs per sim step (median and best over repeats; process time, which moves less than wall time
on a shared machine). Encoding and decoding are included (they are the node's work too).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.config import load_config
from quadscout.common.node import Node


class _Sample:
    def __init__(self, key: str, payload: bytes, encoding: str) -> None:
        self.key_expr, self._payload, self.encoding = key, payload, encoding
        self.payload = self
        self.kind = None

    def to_bytes(self) -> bytes:
        return self._payload


class _Entity:
    def __init__(self, session: FakeSession, key: str, handler: Any = None) -> None:
        self.session, self.key, self.handler = session, key, handler
        self.queue: deque = deque()

    def try_recv(self) -> _Sample | None:
        return self.queue.popleft() if self.queue else None

    def put(self, payload: bytes) -> None:
        self.session.sent.append((self.key, payload))

    def undeclare(self) -> None:
        if self.session.subs.get(self.key) is self:
            del self.session.subs[self.key]


class FakeSession:
    """What Bus and Node call on a zenoh.Session, kept in the process: subscribers by key, no network."""

    def __init__(self) -> None:
        self.subs: dict[str, _Entity] = {}
        self.sent: list[tuple[str, bytes]] = []

    def declare_subscriber(self, key: str, handler: Any = None, **_: Any) -> _Entity:
        ent = _Entity(self, key, handler if callable(handler) else None)
        self.subs[key] = ent
        return ent

    def declare_publisher(self, key: str, **_: Any) -> _Entity:
        return _Entity(self, key)

    def declare_queryable(self, key: str, handler: Any) -> _Entity:
        return _Entity(self, key)

    def declare_token(self, key: str) -> _Entity:
        return _Entity(self, key)

    def liveliness(self) -> FakeSession:
        return self

    def get(self, key: str, *args: Any, **_: Any) -> list:
        return []

    def close(self) -> None:
        pass

    def deliver(self, key: str, payload: bytes, encoding: str) -> None:
        """A sample arrives: the callback runs (as on a Zenoh thread), or it waits in the polled queue."""
        ent = self.subs[key]
        sample = _Sample(key, payload, encoding)
        if ent.handler is not None:
            ent.handler(sample)
        else:
            ent.queue.append(sample)


def config(tmp: Path):
    path = tmp / "stack.toml"
    path.write_text("[stack]\nservices = ['sim', 'flight']\nlockstep = true\nlockstep_delay = 0.02\n"
                    "sync_period = 0.005\n")
    return load_config(path, check_services=False)


def bench_flight(cfg, steps: int) -> float:
    """CPU s per sim step of a lockstep consumer."""
    session = FakeSession()
    node = Node("flight", cfg, session=session)
    last = {"x": 0.0}
    node.subscribe(K.SIM_TRUTH, lambda m: last.__setitem__("x", float(m.position[0])))
    node.timer(0.02, lambda stamp: node.publish(K.CMD_VEL, M.VelocityCommand(node.header("body"), last["x"],
                                                                             0.0, 0.0, 0.0)))
    truth_key = node.keys.data(K.SIM_TRUTH)
    samples = []
    for i in range(steps):
        t = round(0.005 * i, 9)
        # a report every step: one state per batch, the sim's report riding on it (Bus.flush)
        truth = M.TruthBatch.of([M.Truth(M.Header(t), np.array([t, 0.0, 0.0]))])
        truth.header.seq, truth.progress, truth.seqs = i + 1, t, {K.SIM_TRUTH: i + 1}
        samples.append(M.encode(truth))
    t0 = time.process_time()
    for truth, enc in samples:
        session.deliver(truth_key, truth, enc)
        node.spin_once(0.0)
    cpu = time.process_time() - t0
    handled, ticks = node.bus.msgs_in[K.SIM_TRUTH], node.bus.msgs_out[K.CMD_VEL]
    node.close()
    # every truth taken in, and the timer ticked through the run (the last ticks wait for the next report)
    assert handled == steps and ticks >= steps // 4 - 2, (handled, ticks)
    return cpu / steps


def bench_sim(cfg, steps: int) -> float:
    """CPU s per sim step of the time source."""
    session = FakeSession()
    node = Node("sim", cfg, session=session)
    applied: list[float] = []
    node.subscribe(K.CMD_VEL, lambda m: applied.append(m.vx))
    node.track("flight", wait_when_dead=True)
    cmd_key, progress_key = node.keys.data(K.CMD_VEL), node.keys.progress("flight")
    back = []
    for i in range(steps):
        t = round(0.005 * i, 9)
        if i % 4 == 0:
            cmd = M.encode(M.VelocityCommand(M.Header(t, i // 4 + 1, "body"), t, 0.0, 0.0, 0.0))
        else:
            cmd = None
        back.append((cmd, M.encode(M.Progress(M.Header(t), "flight", {K.CMD_VEL: i // 4 + 1}))))
    t0 = time.process_time()
    for i, (cmd, (report, penc)) in enumerate(back):
        t = round(0.005 * i, 9)
        node.pump()
        node.watermark()
        node.process_until(t)
        node.now = t
        node.publish(K.SIM_TRUTH, M.Truth(node.header(), np.array([t, 0.0, 0.0])))
        node.report_progress(t)
        if cmd is not None:
            session.deliver(cmd_key, *cmd)
        session.deliver(progress_key, report, penc)
    cpu = time.process_time() - t0
    node.close()
    assert len(applied) >= steps // 4 - 8, len(applied)  # the commands come back and are applied
    return cpu / steps


def main() -> None:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=200.0, help="sim seconds per run (200 steps each)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    steps = int(args.seconds / 0.005)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = config(Path(tmp))
        rows: dict[str, list[float]] = {"flight": [], "sim": []}
        for _ in range(args.repeats):  # interleaved, so load from other processes falls on both alike
            rows["flight"].append(bench_flight(cfg, steps))
            rows["sim"].append(bench_sim(cfg, steps))
    for name, v in rows.items():
        print(f"{name:<7} {statistics.median(v) * 1e6:7.2f} µs CPU per sim step (best {min(v) * 1e6:7.2f}), "
              f"{steps} steps x {args.repeats}")


if __name__ == "__main__":
    main()
