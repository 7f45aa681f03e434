"""Run inside the vehicle's network namespace by test_e2e_two_hosts.py: one JSON line per message of sim/truth,
cmd/vel and flight/status, with the wall time it arrived, until killed.

    python tests/e2e/netns_observer.py ENDPOINT CREDENTIAL OUT.jsonl
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time

import zenoh

from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import ZenohParams


def main(endpoint: str, credential: str, out: str) -> int:
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    lock = threading.Lock()
    fh = open(out, "w", buffering=1)  # noqa: SIM115 - closed at the end

    def write(obj: dict) -> None:
        with lock:
            fh.write(json.dumps(obj) + "\n")

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = M.decode(key, sample.payload.to_bytes(), str(sample.encoding))
        except M.DecodeError:
            return
        rec = {"wall": time.monotonic(), "key": key.split("/", 2)[2], "t": msg.header.stamp}
        if isinstance(msg, M.Truth):
            rec.update(x=float(msg.position[0]), y=float(msg.position[1]), z=float(msg.position[2]),
                       v=math.hypot(float(msg.velocity[0]), float(msg.velocity[1])), armed=bool(msg.armed))
        elif isinstance(msg, M.VelocityCommand):
            rec.update(vx=msg.vx, vy=msg.vy)
        elif isinstance(msg, M.FlightStatus):
            rec.update(state=msg.state, stale=bool(msg.pose_stale))
        write(rec)

    while not stop.is_set():
        try:
            session = zenoh.open(zenoh_config(ZenohParams(connect=[endpoint]), mode="client", credential=credential))
            break
        except zenoh.ZError:
            time.sleep(0.5)
    else:
        return 0
    subs = [session.declare_subscriber(f"quadscout/uav1/{t}", on_sample)
            for t in ("sim/truth", "cmd/vel", "flight/status")]
    write({"wall": time.monotonic(), "key": "observer", "t": -1.0})
    stop.wait()
    for s in subs:
        s.undeclare()
    session.close()
    fh.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
