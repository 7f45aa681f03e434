"""Bus benchmarks: codec cost, one-hop latency between processes, throughput.

    python benchmarks/bus.py [--quick]

1. encode + decode of a 1081-beam LaserScan (median must be ≤ 20 µs);
2. latency from a publisher to a subscriber in another process, at 40 Hz and 200 Hz, both as Zenoh peers
   (one hop) and as clients through a router (the stack's topology); median must be ≤ 0.3 ms; p99 too;
3. throughput of 4.3 KB messages (a LaserScan's size), publisher and subscriber in separate processes.

Timestamps are CLOCK_MONOTONIC, which every process on the machine shares.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from quadscout.common import messages as M  # noqa: E402


def bench_codec(n: int) -> dict:
    scan = M.LaserScan(M.Header(1.0, 1, "laser"), -2.356, 0.004363, 0.1, 30.0,
                       np.random.default_rng(0).uniform(0.1, 30, 1081).astype(np.float32))
    key = "quadscout/uav1/sensor/scan"
    for _ in range(1000):
        M.decode(key, *M.encode(scan))
    enc, both = [], []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        p, e = M.encode(scan)
        t1 = time.perf_counter_ns()
        M.decode(key, p, e)
        t2 = time.perf_counter_ns()
        enc.append(t1 - t0)
        both.append(t2 - t0)
    return {"bytes": len(p), "encode_us": np.median(enc) / 1e3, "encode_decode_us": np.median(both) / 1e3,
            "encode_decode_p99_us": np.percentile(both, 99) / 1e3}


SUBSCRIBER = r"""
import json, sys, time, zenoh
mode, ep, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
c = zenoh.Config()
c.insert_json5("mode", json.dumps(mode))
c.insert_json5("scouting/multicast/enabled", "false")
if mode == "peer":
    c.insert_json5("listen/endpoints", json.dumps([ep]))
    c.insert_json5("connect/endpoints", "[]")
else:
    c.insert_json5("connect/endpoints", json.dumps([ep]))
s = zenoh.open(c)
lat, count = [], [0]
first = [None]
def on(sample):
    now = time.monotonic_ns()
    b = sample.payload.to_bytes()
    sent = int.from_bytes(b[:8], "little")
    if first[0] is None:
        first[0] = now
    count[0] += 1
    if sent:
        lat.append(now - sent)
sub = s.declare_subscriber("bench/**", on)
print("ready", flush=True)
for line in sys.stdin:
    if line.strip() == "report":
        print(json.dumps({"lat_ns": lat, "count": count[0], "first": first[0], "last": time.monotonic_ns()}),
              flush=True)
        lat.clear(); count[0] = 0; first[0] = None
    elif line.strip() == "quit":
        break
sub.undeclare(); s.close()
"""


EXPRESS = "--express" in sys.argv


def open_pub(mode: str, ep: str):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("listen/endpoints", "[]")
    return zenoh.open(c)


def bench_latency_and_throughput(quick: bool) -> list[dict]:
    import zenoh

    rows = []
    for topology in ("peer", "router"):
        port = 7600 + (0 if topology == "peer" else 1)
        ep = f"tcp/127.0.0.1:{port}"
        router = None
        if topology == "router":
            rc = zenoh.Config()
            rc.insert_json5("mode", '"router"')
            rc.insert_json5("listen/endpoints", json.dumps([ep]))
            rc.insert_json5("scouting/multicast/enabled", "false")
            router = zenoh.open(rc)
            sub_mode = pub_mode = "client"
        else:
            sub_mode, pub_mode = "peer", "peer"
        sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, sub_mode, ep, "0"], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
        assert sub.stdout.readline().strip() == "ready"
        session = open_pub(pub_mode, ep)
        pub = session.declare_publisher("bench/scan", congestion_control=zenoh.CongestionControl.BLOCK, express=EXPRESS)
        time.sleep(0.5)
        payload = bytearray(4300)
        for rate in (40, 200):
            n = int(rate * (3 if quick else 10))
            period = 1.0 / rate
            t_next = time.monotonic()
            for _ in range(n):
                payload[:8] = time.monotonic_ns().to_bytes(8, "little")
                pub.put(bytes(payload))
                t_next += period
                time.sleep(max(0.0, t_next - time.monotonic()))
            time.sleep(0.2)
            sub.stdin.write("report\n")
            sub.stdin.flush()
            res = json.loads(sub.stdout.readline())
            lat = np.asarray(res["lat_ns"]) / 1e6
            rows.append({"topology": topology, "rate_hz": rate, "n": len(lat), "median_ms": float(np.median(lat)),
                         "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max())})
        # throughput: as fast as the publisher can go, for a fixed count
        n = 20000 if quick else 100000
        zero = bytes(4300)
        t0 = time.monotonic()
        for _ in range(n):
            pub.put(zero)
        t_pub = time.monotonic() - t0
        time.sleep(1.0)
        sub.stdin.write("report\n")
        sub.stdin.flush()
        res = json.loads(sub.stdout.readline())
        span = (res["last"] - res["first"]) / 1e9 if res["first"] else float("nan")
        rows.append({"topology": topology, "throughput_msgs_s": res["count"] / max(t_pub, span - 1.0),
                     "received": res["count"], "sent": n, "publish_msgs_s": n / t_pub})
        sub.stdin.write("quit\n")
        sub.stdin.flush()
        sub.wait(timeout=10)
        pub.undeclare()
        session.close()
        if router is not None:
            router.close()
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--express", action="store_true", help="publish with Zenoh express (no batching)")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
          f"{len(__import__('os').sched_getaffinity(0))} cores")
    c = bench_codec(20000 if args.quick else 100000)
    print(f"LaserScan 1081 beams: {c['bytes']} B; encode {c['encode_us']:.1f} µs; encode+decode median "
          f"{c['encode_decode_us']:.1f} µs (p99 {c['encode_decode_p99_us']:.1f} µs)  [target ≤ 20 µs]")
    for r in bench_latency_and_throughput(args.quick):
        if "rate_hz" in r:
            print(f"latency {r['topology']:>6} {r['rate_hz']:>3} Hz: median {r['median_ms']:.3f} ms, "
                  f"p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms (n={r['n']})  [target median ≤ 0.3 ms]")
        else:
            print(f"throughput {r['topology']:>6}, 4.3 KB: {r['throughput_msgs_s']:,.0f} msg/s received "
                  f"({r['received']}/{r['sent']}; publisher alone {r['publish_msgs_s']:,.0f} msg/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
