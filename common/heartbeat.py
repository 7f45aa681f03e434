"""A service's 1 Hz heartbeat: what `quadscout list` and the metrics service show of its health.

`HeartbeatThread` publishes what `beat()` builds on a daemon thread, so a service busy in a handler still
reports; a failure to build or publish is logged at debug level and never reaches the service.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from typing import Any

from quadscout.common import messages as M

log = logging.getLogger("quadscout.node")

PERIOD = 1.0  # wall s between heartbeats


def last_stamp(done: float, now: float, latest: float) -> float:
    """The sim time (s) a heartbeat reports as the service's last: its lockstep progress when it has any,
    else the stamp of what it is handling (nan before it has seen anything)."""
    if math.isfinite(done):
        return done
    return now if now or latest > -math.inf else math.nan


def heartbeat_message(service: str, pid: int, now: float, uptime: float, last: float, msgs_in: dict[str, int],
                      msgs_out: dict[str, int], decode_errors: dict[str, int], counters: dict[str, Any]) -> M.Heartbeat:
    """The heartbeat of `service` at sim time `now` (s), up `uptime` wall s; counter floats as floats."""
    return M.Heartbeat(
        M.Header(now, 0, "world"), service, pid, uptime, float(last), dict(msgs_in), dict(msgs_out),
        dict(decode_errors), {k: (float(v) if isinstance(v, float) else v) for k, v in counters.items()})


class HeartbeatThread:
    """Calls `publish()` every `period` wall s until `stop` is set."""

    def __init__(self, publish: Callable[[], None], stop: threading.Event, period: float = PERIOD) -> None:
        self._publish = publish
        self._stop = stop
        self.period = period
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="heartbeat", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.period):
            try:
                self._publish()
            except Exception as e:  # the heartbeat must never take the service down
                log.debug("heartbeat failed: %s", e)

    def join(self, timeout: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout=timeout)
