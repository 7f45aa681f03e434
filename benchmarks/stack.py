"""Stack speed: the real-time factor of the full multi-process stack at rtf = max, and where the CPU goes.

    python benchmarks/stack.py [--map map1 [--map map2]] [--runs 3] [--sim-seconds 60] [--warmup 10]
                               [--profile-rate 50] [--sim-sensors 20] [--hops] [--set k=v ...] [--json FILE]

Starts the default stack (every service its own process, every 40 Hz scan matched) through the supervisor
on a free port, lets the mission fly, and over a fixed stretch of sim time (t = warmup → warmup + sim-seconds)
measures sim seconds per wall second and each process's CPU time (utime + stime from /proc) per sim second.

Why CPU per sim second: two cores cannot run the stack faster than 2 / (CPU s per sim s), and on a shared
machine it is the figure that moves least (the real-time factor also waits on every other job's turn).

Where the CPU goes, per service, in CPU s per sim s: the services run with QUADSCOUT_CPU_PARTS=1, so each
heartbeat carries its main thread's CPU time split where the runtime hands over (common/profiling.py): work
(its handlers' own code; the sim's stepping), codec (encode, decode), zenoh (put, taking polled samples),
wake (sleeping until something arrives and waking up), lockstep (the rest of the loop: inbox, event queue,
watermark, progress reports). /proc gives the CPU of the other threads: callbacks (the Python threads
zenoh-python runs subscription callbacks on, and the heartbeat) and native (Zenoh's own runtime threads).
The split costs ~1 µs per hand-over; `--no-parts` measures without it. `--py-spy RATE` also samples every
service with py-spy (the `bench` extra) and, with `--top N`, lists each one's most sampled frames.

The yardstick: before each stack, `--sim-sensors S` flies sim + sensors alone for S wall seconds
(benchmarks/sim_sensors.py, hovering) — the vehicle side alone, how fast the machine is right then — and the
stack's factor is also given as a fraction of it. The load average and a fixed one-thread workload (2 000
encodes and decodes of a UwbFix message, best of 5: `reference ms`) are printed beside each run too. `--runs N`
flies N fresh stacks per map, maps interleaved, and ends with the median and range of each figure.

--hops also takes every progress report and says how long after the sim's report of a stamp each service
reported the same stamp (wall ms, as this process receives them): the latency of each stage of the
lockstep pipeline. Taking ~160 reports per wall second itself slows the stack by ~10 %.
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402
from cpu_breakdown import Sampler, thread_cpu  # noqa: E402
from sim_sensors import cpu_seconds  # noqa: E402
from sim_sensors import measure as measure_sim_sensors  # noqa: E402

from quadscout.common import keys as K  # noqa: E402
from quadscout.common import messages as M  # noqa: E402
from quadscout.common.bus import open_session  # noqa: E402
from quadscout.common.config import load_config  # noqa: E402
from quadscout.supervisor import Supervisor  # noqa: E402

PARTS = ("work", "codec", "zenoh", "wake", "lockstep", "callbacks", "native")
TARGET_CPU = 0.2  # services' CPU s per sim s (issue 20)
TARGET_RTF = 10.0
TARGET_RATIO = 0.5  # of sim + sensors alone


def reference_ms() -> float:
    """Wall ms of a fixed one-thread workload like the services' own (encode and decode a UwbFix message 2 000
    times), best of 5. This VM's speed drifts by a third from hour to hour; a run's real-time factor times its
    reference time compares across hours better than the factor alone."""
    msg = M.UwbFix(M.Header(1.0, 1, "world"), np.ones(3), np.eye(3), 6, 0.05)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(2000):
            M.decode("quadscout/ref/state/uwb_fix", *M.encode(msg), M.UwbFix)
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
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--map", dest="maps", action="append", default=None,
                    help="world (repeatable; runs interleave the maps); default map1")
    ap.add_argument("--algorithm", default="target")
    ap.add_argument("--sim-seconds", type=float, default=60.0,
                    help="sim seconds measured (a fixed stretch of the mission, so runs compare)")
    ap.add_argument("--warmup", type=float, default=10.0, help="sim seconds before measuring")
    ap.add_argument("--hops", action="store_true", help="latency of each service's progress behind the sim's")
    ap.add_argument("--runs", type=int, default=1, help="fresh stacks per map, measured one after the other")
    ap.add_argument("--no-parts", action="store_true", help="no CPU split by part (QUADSCOUT_CPU_PARTS off)")
    ap.add_argument("--py-spy", dest="py_spy", type=int, default=0, metavar="RATE",
                    help="also sample every service with py-spy at RATE Hz (see --top)")
    ap.add_argument("--sim-sensors", type=float, default=20.0,
                    help="wall s of sim + sensors alone before each stack, the yardstick (0: skip)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="a stack config override")
    ap.add_argument("--gil", action="store_true", help="py-spy samples only the thread holding the GIL")
    ap.add_argument("--top", type=int, default=10, help="with --py-spy: each service's N most sampled frames")
    ap.add_argument("--json", default=None, help="also write every run's figures to this file")
    args = ap.parse_args()
    maps = args.maps or ["map1"]
    if args.py_spy and not Sampler.available():
        print("py-spy not found (pip install -e '.[bench]'); measuring without it")
        args.py_spy = 0
    if not args.no_parts:
        os.environ["QUADSCOUT_CPU_PARTS"] = "1"  # the services inherit the supervisor's environment
    runs: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for i in range(max(1, args.runs)):
        for m in maps:
            print(f"\n=== {m}, run {i + 1} of {args.runs} ===", flush=True)
            yard = None
            if args.sim_sensors > 0:
                yard = measure_sim_sensors(seconds=args.sim_sensors, extra=args.overrides)
                print(f"sim + sensors alone (benchmarks/sim_sensors.py, hovering on {yard['map']}): "
                      f"{yard['rtf']:.1f}× real time", flush=True)
            r = measure(args, m)
            r["sim_sensors_rtf"] = yard["rtf"] if yard else None
            if yard:
                print(f"stack / sim + sensors alone: {r['rtf'] / yard['rtf']:.2f}")
            runs[m].append(r)
    for m, rs in runs.items():
        summarize(m, rs)
    if args.json:
        Path(args.json).write_text(json.dumps(runs, indent=1))
    return 0


def _fmt_range(v: list[float], f: str = ".3f") -> str:
    v = sorted(x for x in v if x == x)
    if not v:
        return "—"
    med = statistics.median(v)
    return f"{med:{f}}" if len(v) == 1 else f"{med:{f}} ({v[0]:{f}}–{v[-1]:{f}})"


def summarize(map_name: str, rs: list[dict[str, Any]]) -> None:
    """The median over runs of every figure, and the issue's three targets."""
    print(f"\n=== {map_name}: {len(rs)} run(s); medians (ranges) ===")
    rtf = [r["rtf"] for r in rs]
    yard = [r["sim_sensors_rtf"] for r in rs if r["sim_sensors_rtf"]]
    ratio = [r["rtf"] / r["sim_sensors_rtf"] for r in rs if r["sim_sensors_rtf"]]
    services = list(rs[0]["cpu_per_sim_s"])
    have_parts = all(r.get("parts") for r in rs)
    head = f"{'process':<12} {'CPU s per sim s':>22}"
    if have_parts:
        head += "".join(f" {p:>8}" for p in PARTS)
    print(head)
    for n in services:
        line = f"{n:<12} {_fmt_range([r['cpu_per_sim_s'].get(n, float('nan')) for r in rs]):>22}"
        if have_parts:
            line += "".join(f" {statistics.median(r['parts'][n][p] for r in rs):8.3f}" for p in PARTS)
        print(line)
    totals = [sum(r["cpu_per_sim_s"].values()) for r in rs]
    line = f"{'services':<12} {_fmt_range(totals):>22}"
    if have_parts:
        line += "".join(f" {statistics.median(sum(r['parts'][n][p] for n in services) for r in rs):8.3f}"
                        for p in PARTS)
    print(line)
    print(f"{'router+tool':<12} {_fmt_range([r['router_per_sim_s'] for r in rs]):>22}")
    loads = [r["load"][0] for r in rs]
    print(f"load average during the runs: {min(loads):.1f}–{max(loads):.1f} (2 cores; a quiet machine is < 1)")
    med_cpu, med_rtf = statistics.median(totals), statistics.median(rtf)
    print(f"targets (issue 20):\n"
          f"  services' CPU per sim s ≤ {TARGET_CPU}: {_fmt_range(totals)} → "
          f"{'met' if med_cpu <= TARGET_CPU else 'not met'} at the median; at most "
          f"{2 / med_cpu:.1f}× real time on 2 cores\n"
          f"  real-time factor ≥ {TARGET_RTF:.0f}× (quiet machine): {_fmt_range(rtf, '.2f')} → "
          f"{'met' if med_rtf >= TARGET_RTF else 'not met'}{'' if max(loads) < 1.5 else ' (machine not quiet)'}")
    if ratio:
        print(f"  ≥ {TARGET_RATIO} × sim + sensors alone ({_fmt_range(yard, '.1f')}×): {_fmt_range(ratio, '.2f')} → "
              f"{'met' if statistics.median(ratio) >= TARGET_RATIO else 'not met'}")
    print(json.dumps({"map": map_name, "rtf": rtf, "rtf_median": med_rtf, "cpu_per_sim_s": totals,
                      "sim_sensors_rtf": yard, "ratio": ratio}))


def split_parts(pid: int, total: float, threads0: dict, threads1: dict, hb0: dict[str, float],
                hb1: dict[str, float], per: float) -> dict[str, float]:
    """One service's window CPU `total` (s) by part, per sim s: its main thread's CPU shared out as its
    heartbeats' cpu_* counters moved over the window, the other threads' CPU from /proc by kind."""
    def moved(tid_filter) -> float:
        return sum(cpu - threads0.get(tid, (name, 0.0))[1] for tid, (name, cpu) in threads1.items()
                   if tid_filter(tid, name))

    main = moved(lambda tid, name: tid == pid)
    callbacks = moved(lambda tid, name: tid != pid and name.startswith("python"))
    native = moved(lambda tid, name: not name.startswith("python"))
    # threads that ended within the window are in the process total only: count them as callbacks
    callbacks += max(0.0, total - main - callbacks - native)
    deltas = {p: max(0.0, hb1.get(p, 0.0) - hb0.get(p, 0.0)) for p in PARTS[:5]}
    s = sum(deltas.values())
    out = {p: (main * deltas[p] / s if s > 0 else 0.0) / per for p in PARTS[:5]}
    if s <= 0:
        out["lockstep"] = main / per
    out["callbacks"], out["native"] = callbacks / per, native / per
    return out


def measure(args: argparse.Namespace, map_name: str) -> dict[str, Any]:
    """One fresh stack: prints its table and returns its figures."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f'["tcp/127.0.0.1:{port}"]'
    overrides = [f"zenoh.router_listen={ep}", f"zenoh.connect={ep}", f'stack.map="{map_name}"',
                 f'navigation.algorithm="{args.algorithm}"', 'stack.rtf="max"', f'stack.vehicle="bench{port}"',
                 *args.overrides]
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

    def snapshot() -> dict[str, tuple[float, int, int, dict[str, float], int]]:
        """service → (last stamp, samples taken in, messages published, cpu_* counters) from its latest heartbeat."""
        with lock:
            return {n: (hb.last_stamp, int(hb.counters.get("samples_in", 0)), sum(hb.msgs_out.values()),
                        {k[4:]: float(v) for k, v in hb.counters.items() if k.startswith("cpu_")},
                        int(hb.counters.get("wakeups", 0)))
                    for n, hb in latest.items() if n != "clock"}

    ref0 = reference_ms()
    load0 = os.getloadavg()[0]
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"map {map_name}, {args.algorithm}; load average {load0:.1f}; reference workload {ref0:.1f} ms", flush=True)
    t_up = time.monotonic()
    sup.start()
    up_s = time.monotonic() - t_up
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
    sampler = None
    try:
        end = time.monotonic() + 600
        while sim_time() < args.warmup and time.monotonic() < end:
            time.sleep(0.2)
            sup.poll()
        pids = {n: c.proc.pid for n, c in sup.children.items() if c.proc is not None}
        time.sleep(1.1)  # a fresh heartbeat from everyone
        hb0 = snapshot()
        if args.py_spy:
            sampler = Sampler(pids, args.py_spy, args.gil)
            sampler.start()
        threads0 = {n: thread_cpu(p) for n, p in pids.items()}
        cpu0 = {n: cpu_seconds(p) for n, p in pids.items()}
        me0 = time.process_time()
        w0, s0 = time.monotonic(), sim_time()
        while sim_time() - s0 < args.sim_seconds and time.monotonic() - w0 < 900:
            time.sleep(0.05)
            if not sup.poll():
                print(f"stack stopped: {sup.failure}")
                break
        w1, s1 = time.monotonic(), sim_time()
        threads1 = {n: thread_cpu(p) for n, p in pids.items()}
        cpu1 = {n: cpu_seconds(p) for n, p in pids.items()}
        me1 = time.process_time()
        counts = sampler.stop() if sampler is not None else {}
        time.sleep(1.1)
        hb1 = snapshot()
    finally:
        if sampler is not None and not sampler.procs:
            sampler.stop()
        if hops_sub is not None:
            hops_sub.undeclare()
        hb_sub.undeclare()
        sub.undeclare()
        session.close()
        sup.stop()
    wall, simt = w1 - w0, s1 - s0
    rtf = simt / wall if wall > 0 else float("nan")
    ref1 = reference_ms()
    load1 = os.getloadavg()[0]
    print(f"real-time factor: {rtf:.2f}×  ({simt:.1f} sim s in {wall:.1f} wall s, from t={s0:.1f}); stack up in "
          f"{up_s:.1f} s; load average {load0:.1f} → {load1:.1f}; reference workload {ref0:.1f} ms before, "
          f"{ref1:.1f} ms after")
    per = max(simt, 1e-9)
    have_parts = any(hb1.get(n, (0, 0, 0, {}))[3] for n in pids)
    head = f"{'process':<12} {'cores':>6} {'CPU s/sim s':>12}"
    if have_parts:
        head += "".join(f" {p:>9}" for p in PARTS)
    print(head + f" {'in/sim s':>9} {'out/sim s':>9} {'wakes/sim s':>11}")
    rows, parts = {}, {}
    for n in pids:
        d = cpu1[n] - cpu0[n]
        rows[n] = d / per
        rate_in = rate_out = wakes = float("nan")
        if n in hb0 and n in hb1 and hb1[n][0] > hb0[n][0]:
            span = hb1[n][0] - hb0[n][0]
            rate_in, rate_out = (hb1[n][1] - hb0[n][1]) / span, (hb1[n][2] - hb0[n][2]) / span
            wakes = (hb1[n][4] - hb0[n][4]) / span if len(hb1[n]) > 4 else float("nan")
        line = f"{n:<12} {d / wall:6.2f} {d / per:12.3f}"
        if have_parts and n in hb0 and n in hb1:
            parts[n] = split_parts(pids[n], d, threads0[n], threads1[n], hb0[n][3], hb1[n][3], per)
            line += "".join(f" {parts[n][p]:9.3f}" for p in PARTS)
        print(line + f" {rate_in:9.0f} {rate_out:9.0f} {wakes:11.0f}")
    total = sum(rows.values())
    line = f"{'services':<12} {total * per / wall:6.2f} {total:12.3f}"
    if parts:
        line += "".join(f" {sum(parts[n][p] for n in parts):9.3f}" for p in PARTS)
    print(line)
    router = me1 - me0
    print(f"{'router+tool':<12} {router / wall:6.2f} {router / per:12.3f}  (the supervisor's router and this "
          "script's subscriptions, one process)")
    if sampler is not None:
        print(f"{'py-spy':<12} {sampler.cpu / wall:6.2f} {sampler.cpu / per:12.3f}  (the profiler itself, not counted)")
    if counts and args.top:
        for n, (c, frames) in counts.items():
            total_samples = max(1, sum(c.values()))
            print(f"{n}: {total_samples} py-spy samples")
            for (part, frame), k in sorted(frames.items(), key=lambda kv: -kv[1])[:args.top]:
                print(f"  {100 * k / total_samples:5.1f}%  {part:<8} {frame}")
    if args.hops:
        print_hops(reported, s0, s1, [n for n in cfg.stack.services if n != "sim"], cfg.stack.lockstep_delay)
    result = {"map": map_name, "rtf": rtf, "reference_ms": [ref0, ref1], "load": [load0, load1], "up_s": up_s,
              "cpu_per_sim_s": rows, "router_per_sim_s": router / per, "parts": parts}
    print(json.dumps({k: v for k, v in result.items() if k != "parts"}), flush=True)
    return result


if __name__ == "__main__":
    sys.exit(main())
