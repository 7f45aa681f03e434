"""sim + sensors, hovering, at rtf = max: sim seconds per wall second (issue target ≥ 20×).

    python benchmarks/sim_sensors.py [--map map2_obstacles] [--seconds 30] [KEY=VALUE ...]

KEY=VALUE arguments are config overrides, as `--set` takes them (e.g. 'stack.lag={sensors=0.5}'; the default here is 0.25).

Starts a stack of just sim and sensors (lockstep: the sim waits for sensors) through the supervisor;
this script arms the vehicle, climbs to ~1 m and then commands a zero velocity (hover) on cmd/vel, while it
measures the sim clock against the wall clock and each process's CPU. benchmarks/stack.py runs the same
measurement beside each stack it measures (`measure`), as the yardstick of the machine's speed at the time.
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import zenoh  # noqa: E402

from quadscout.common import keys as K  # noqa: E402
from quadscout.common import messages as M  # noqa: E402
from quadscout.common.bus import open_session  # noqa: E402
from quadscout.common.config import load_config  # noqa: E402
from quadscout.supervisor import Supervisor  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """utime + stime (s) of process `pid`, NaN once it has gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return float("nan")


def measure(map_name: str = "map2_obstacles", seconds: float = 30.0, extra: list[str] | None = None) -> dict[str, Any]:
    """One sim + sensors stack hovering for `seconds` of wall time: {"rtf", "cpu_per_sim_s": {name: s}}."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f'["tcp/127.0.0.1:{port}"]'
    overrides = [f"zenoh.router_listen={ep}", f"zenoh.connect={ep}", f'stack.map="{map_name}"', 'stack.rtf="max"',
                 'stack.services=["sim","sensors"]', 'stack.required=["sim","sensors"]',
                 f'stack.vehicle="simbench{port}"',
                 # in this two-service stack nothing else holds the sim to sensors: give it the lag that
                 # lets the two pipeline (docs/benchmarks/sensors.md)
                 'stack.start=1', 'stack.lag={sensors=0.25}', *(extra or [])]
    cfg = load_config(None, overrides)
    sup = Supervisor(cfg, config_path=cfg.source, overrides=overrides, out=io.StringIO(), color=False)
    k = K.Keys(cfg.stack.vehicle)
    state = {"t": 0.0}
    lock = threading.Lock()

    def on_clock(sample: zenoh.Sample) -> None:
        msg = M.decode(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), M.Clock)
        with lock:
            state["t"] = msg.header.stamp

    def now() -> float:
        with lock:
            return state["t"]

    sup.start()
    session = open_session(cfg.zenoh, tool=True)
    sub = session.declare_subscriber(k.data(K.SIM_CLOCK), on_clock)

    def put(topic: str, msg) -> None:
        payload, enc = M.encode(msg)
        session.put(k.data(topic), payload, encoding=zenoh.Encoding(enc))

    try:
        put(K.CMD_ARM, M.ArmCommand(M.Header(now()), True))
        end = time.monotonic() + 120
        while now() < 4.0 and time.monotonic() < end:  # climb
            put(K.CMD_VEL, M.VelocityCommand(M.Header(now(), 0, "body"), 0.0, 0.0, 0.3, 0.0))
            time.sleep(0.01)
        pids = {n: c.proc.pid for n, c in sup.children.items()}
        cpu0 = {n: cpu_seconds(p) for n, p in pids.items()}
        w0, s0 = time.monotonic(), now()
        while time.monotonic() - w0 < seconds:  # hover: keep the failsafe quiet with zero commands
            put(K.CMD_VEL, M.VelocityCommand(M.Header(now(), 0, "body"), 0.0, 0.0, 0.0, 0.0))
            time.sleep(0.01)
        w1, s1 = time.monotonic(), now()
        cpu1 = {n: cpu_seconds(p) for n, p in pids.items()}
    finally:
        sub.undeclare()
        session.close()
        sup.stop()
    wall, simt = w1 - w0, s1 - s0
    return {"map": map_name, "rtf": simt / wall if wall > 0 else float("nan"), "sim_s": simt, "wall_s": wall,
            "cpu_per_sim_s": {n: (cpu1[n] - cpu0[n]) / max(simt, 1e-9) for n in pids},
            "cores": {n: (cpu1[n] - cpu0[n]) / max(wall, 1e-9) for n in pids}}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--map", default="map2_obstacles")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, as --set takes them")
    args = ap.parse_args()
    r = measure(args.map, args.seconds, args.overrides)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"load {os.getloadavg()[0]:.1f}")
    print(f"sim + sensors hovering on {args.map}: {r['rtf']:.1f}× real time ({r['sim_s']:.1f} sim s in "
          f"{r['wall_s']:.1f} s)  [target ≥ 20×]")
    for n, c in r["cpu_per_sim_s"].items():
        print(f"  {n:<8} {r['cores'][n]:5.2f} cores  {1e3 * c:6.1f} ms CPU per sim s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
