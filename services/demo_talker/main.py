"""Publishes sim/clock and a sine-wave Range on sensor/sonar, paced at the stack's real-time factor."""

from __future__ import annotations

import math
import time

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.node import Node, run_service


def loop(node: Node, _state: object) -> None:
    p = node.cfg.service("demo_talker")
    rtf = node.cfg.stack.rtf_value()
    dt = 1.0 / p.rate
    t0, k = time.monotonic(), 0
    while not node.stopped:
        stamp = k * dt
        node.now = stamp
        node.publish(K.SIM_CLOCK, M.Clock(node.header(), rtf if math.isfinite(rtf) else 0.0))
        rng = p.altitude + p.amplitude * math.sin(2 * math.pi * stamp / p.period)
        node.publish(K.SENSOR_SONAR, M.Range(node.header("sonar"), rng, 0.03, 3.0, 0.5))
        node.pump()  # keeps liveliness and stray input handled
        k += 1
        wake = t0 + stamp / rtf if math.isfinite(rtf) else time.monotonic()
        node.wait(max(0.0, wake - time.monotonic()) if math.isfinite(rtf) else 0.0)


def main(argv: list[str] | None = None) -> int:
    return run_service("demo_talker", lambda node: None, argv, loop=loop)
