"""Stack speed: the real-time factor of the full multi-process stack at rtf = max, and where the CPU goes.

    python benchmarks/stack.py [--map map1] [--sim-seconds 60] [--warmup 10] [--runs 1] [--hops] [--set k=v ...]

Starts the default stack (every service its own process, every 40 Hz scan matched) through the supervisor
on a free port, lets the mission fly, and over a fixed stretch of sim time measures sim seconds per wall second
and each process's CPU time (utime + stime from /proc), per wall second and per sim second.

--hops also takes every progress report and says how long after the sim's report of a stamp each service
reported the same stamp (wall ms, as this process receives them): the latency of each stage of the
lockstep pipeline. Taking ~160 reports per wall second itself slows the stack by ~10 %.

Before and after, it times a fixed one-thread workload (`reference_ms`): how fast the machine is right then.
This VM's speed moves by ±20 % from one minute to the next, so one run says little: `--runs N` flies N fresh
stacks one after the other and ends with the median, minimum and maximum.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import socket
import statistics
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from quadscout.common import keys as K  # noqa: E402
from quadscout.common import messages as M  # noqa: E402
from quadscout.common.bus import open_session  # noqa: E402
from quadscout.common.config import load_config  # noqa: E402
from quadscout.supervisor import Supervisor  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return float("nan")


def reference_ms() -> float:
    """Wall ms of a fixed one-thread workload like the services' own (encode and decode a Truth message 2 000
    times), best of 5. This VM's speed drifts by a third from hour to hour; a run's real-time factor times its
    reference time compares across hours better than the factor alone."""
    msg = M.Truth(M.Header(1.0, 1, "world"), np.ones(3), np.array([0.0, 0.0, 0.0, 1.0]), np.ones(3), np.ones(3),
                  np.ones(3), True)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(2000):
            M.decode("quadscout/ref/sim/truth", *M.encode(msg), M.Truth)
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def print_hops(reported: dict[float, dict[str, float]], s0: float, s1: float, services: list[str],
               delay: float) -> None:
    """Per service: wall ms from the sim's report of a stamp to the service's report of it (median, p90)."""
    def pct(v: list[float], q: float) -> float:
        return sorted(v)[int(q * (len(v) - 1))] if v else float("nan")

    stamps = [t for t in sorted(reported) if s0 <= t <= s1 and "sim" in reported[t]]
    print(f"{'stage':<12} {'ms after the sim (median)':>26} {'p90':>8}")
    for name in services:
        lag = [(reported[t][name] - reported[t]["sim"]) * 1e3 for t in stamps if name in reported[t]]
        print(f"{name:<12} {pct(lag, 0.5):26.2f} {pct(lag, 0.9):8.2f}")
    back = [(reported[round(t + delay, 6)]["sim"] - reported[t]["flight"]) * 1e3 for t in stamps
            if "flight" in reported[t] and "sim" in reported.get(round(t + delay, 6), {})]
    print(f"{'flight → sim':<12} {pct(back, 0.5):26.2f} {pct(back, 0.9):8.2f}  (flight's t to the sim's t + delay)")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--map", default="map1")
    ap.add_argument("--algorithm", default="target")
    ap.add_argument("--sim-seconds", type=float, default=60.0,
                    help="sim seconds measured (a fixed stretch of the mission, so runs compare)")
    ap.add_argument("--warmup", type=float, default=10.0, help="sim seconds before measuring")
    ap.add_argument("--hops", action="store_true", help="latency of each service's progress behind the sim's")
    ap.add_argument("--runs", type=int, default=1, help="fresh stacks measured one after the other")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    runs = [measure(args) for _ in range(max(1, args.runs))]
    if len(runs) > 1:
        rtf = sorted(r["rtf"] for r in runs)
        cpu = sorted(sum(r["cpu_per_sim_s"].values()) for r in runs)
        print(f"{len(runs)} runs: real-time factor median {statistics.median(rtf):.2f}× (min {rtf[0]:.2f}, max "
              f"{rtf[-1]:.2f}); services' CPU s per sim s median {statistics.median(cpu):.3f}")
        print(json.dumps({"map": args.map, "rtf": [r["rtf"] for r in runs], "rtf_median": statistics.median(rtf)}))
    return 0


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """One fresh stack: prints its table and returns its figures."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f'["tcp/127.0.0.1:{port}"]'
    overrides = [f"zenoh.router_listen={ep}", f"zenoh.connect={ep}", f'stack.map="{args.map}"',
                 f'navigation.algorithm="{args.algorithm}"', 'stack.rtf="max"', *args.overrides]
    cfg = load_config(None, overrides)
    sup = Supervisor(cfg, config_path=cfg.source, overrides=overrides, out=io.StringIO(), color=False)
    latest: dict[str, Any] = {}  # "clock" → the newest Clock; a service's name → its newest Heartbeat
    lock = threading.Lock()

    def decoded(sample: zenoh.Sample, cls: type) -> Any | None:
        try:
            return M.decode(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), cls)
        except M.DecodeError:
            return None

    def keep_latest(cls: type, name_of: Callable[[Any], str]) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            msg = decoded(sample, cls)
            if msg is None:
                return
            with lock:
                latest[name_of(msg)] = msg
        return on_sample

    def sim_time() -> float:
        with lock:
            return latest["clock"].header.stamp if "clock" in latest else 0.0

    def snapshot() -> dict[str, tuple[float, int, int]]:
        """service → (last stamp, samples taken in, messages published) from its latest heartbeat."""
        with lock:
            return {n: (hb.last_stamp, int(hb.counters.get("samples_in", 0)), sum(hb.msgs_out.values()))
                    for n, hb in latest.items() if n != "clock"}

    ref0 = reference_ms()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"map {args.map}, {args.algorithm}; reference workload {ref0:.1f} ms", flush=True)
    sup.start()
    session = open_session(cfg.zenoh, tool=True)
    keys = K.Keys(cfg.stack.vehicle)
    sub = session.declare_subscriber(keys.data(K.SIM_CLOCK), keep_latest(M.Clock, lambda m: "clock"))
    hb_sub = session.declare_subscriber(keys.data(K.STATUS_GROUP + "/*"), keep_latest(M.Heartbeat, lambda m: m.service))
    reported: dict[float, dict[str, float]] = defaultdict(dict)  # stamp → service → wall time its report came

    def on_progress(sample: zenoh.Sample) -> None:
        now = time.monotonic()
        msg = decoded(sample, M.Progress)
        if msg is None:
            return
        with lock:
            reported[round(msg.header.stamp, 6)].setdefault(msg.service, now)

    hops_sub = session.declare_subscriber(keys.prefix + K.SYNC_GROUP + "/*", on_progress) if args.hops else None
    try:
        end = time.monotonic() + 300
        while sim_time() < args.warmup and time.monotonic() < end:
            time.sleep(0.2)
            sup.poll()
        pids = {n: c.proc.pid for n, c in sup.children.items() if c.proc is not None}
        cpu0 = {n: cpu_seconds(p) for n, p in pids.items()}
        me0 = time.process_time()
        w0, s0 = time.monotonic(), sim_time()
        time.sleep(1.1)  # a fresh heartbeat from everyone
        hb0 = snapshot()
        while sim_time() - s0 < args.sim_seconds and time.monotonic() - w0 < 600:
            time.sleep(0.1)
            if not sup.poll():
                print(f"stack stopped: {sup.failure}")
                break
        w1, s1 = time.monotonic(), sim_time()
        cpu1 = {n: cpu_seconds(p) for n, p in pids.items()}
        me1 = time.process_time()
        time.sleep(1.1)
        hb1 = snapshot()
    finally:
        if hops_sub is not None:
            hops_sub.undeclare()
        hb_sub.undeclare()
        sub.undeclare()
        session.close()
        sup.stop()
    wall, simt = w1 - w0, s1 - s0
    rtf = simt / wall if wall > 0 else float("nan")
    ref1 = reference_ms()
    print(f"real-time factor: {rtf:.2f}×  ({simt:.1f} sim s in {wall:.1f} wall s, from t={s0:.1f}); "
          f"reference workload {ref0:.1f} ms before, {ref1:.1f} ms after")
    print(f"{'process':<12} {'CPU cores':>9} {'CPU s per sim s':>16} {'in per sim s':>13} {'out per sim s':>14}")
    rows = {}
    for n in pids:
        d = cpu1[n] - cpu0[n]
        rows[n] = d
        rate_in = rate_out = float("nan")
        if n in hb0 and n in hb1 and hb1[n][0] > hb0[n][0]:
            span = hb1[n][0] - hb0[n][0]
            rate_in, rate_out = (hb1[n][1] - hb0[n][1]) / span, (hb1[n][2] - hb0[n][2]) / span
        print(f"{n:<12} {d / wall:9.2f} {d / max(simt, 1e-9):16.3f} {rate_in:13.0f} {rate_out:14.0f}")
    router = me1 - me0
    print(f"{'router+tool':<12} {router / wall:9.2f} {router / max(simt, 1e-9):16.3f}")
    total = sum(rows.values()) + router
    print(f"{'total':<12} {total / wall:9.2f} {total / max(simt, 1e-9):16.3f}")
    if args.hops:
        print_hops(reported, s0, s1, [n for n in cfg.stack.services if n != "sim"], cfg.stack.lockstep_delay)
    result = {"map": args.map, "rtf": rtf, "reference_ms": [ref0, ref1],
              "cpu_per_sim_s": {n: v / max(simt, 1e-9) for n, v in rows.items()}}
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    sys.exit(main())
