"""Profiling a service on request, for docs/benchmarks.md and benchmarks/stack.py.

    QUADSCOUT_PROFILE=/path/prefix quadscout up      # each service writes /path/prefix_<service>.prof
    QUADSCOUT_CPU_PARTS=1 quadscout up               # each heartbeat counts the loop's CPU s by part

The CPU parts are the service thread's CPU time (`time.thread_time`) split where the runtime hands over:
`work` (handlers and the sim's stepping), `codec` (encode, decode), `zenoh` (put, taking polled samples),
`wake` (sleeping until something arrives, and waking up), and `lockstep` (everything else in the loop: the
inbox, the event queue, watermarks, progress reports). Each hand-over costs two clock reads (~1 µs); the
parts are off unless asked for.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager

ENV = "QUADSCOUT_PROFILE"
PARTS_ENV = "QUADSCOUT_CPU_PARTS"
PARTS = ("work", "codec", "zenoh", "wake", "lockstep")


@contextmanager
def profiled(service: str, env: Mapping[str, str] = os.environ) -> Iterator[None]:
    """Profile the block when `env` sets QUADSCOUT_PROFILE; its stats go to <prefix>_<service>.prof when the
    block ends normally (a loop that raises leaves no half profile)."""
    prefix = env.get(ENV)
    if not prefix:
        yield
        return
    import cProfile

    prof = cProfile.Profile()
    prof.enable()
    yield
    prof.disable()
    prof.dump_stats(f"{prefix}_{service}.prof")


class CpuParts:
    """One thread's CPU time (s) by part: `switch(part)` charges the time since the last switch to the part
    that was current and makes `part` current. Calls from other threads are ignored (the heartbeat thread
    publishes too), so only the thread that made it is measured."""

    def __init__(self) -> None:
        self.totals = dict.fromkeys(PARTS, 0.0)
        self.current = "lockstep"
        self._t = time.thread_time()
        self._owner = threading.get_ident()

    def switch(self, part: str) -> str:
        """Make `part` current; returns the part that was (to switch back to)."""
        if threading.get_ident() != self._owner:
            return part
        now = time.thread_time()
        prev = self.current
        self.totals[prev] += now - self._t
        self._t, self.current = now, part
        return prev

    def counters(self) -> dict[str, float]:
        """cpu_<part> → CPU s so far, for the heartbeat (the current part charged up to now)."""
        out = dict(self.totals)
        out[self.current] += time.thread_time() - self._t if threading.get_ident() == self._owner else 0.0
        return {f"cpu_{p}": round(v, 6) for p, v in out.items()}


def cpu_parts(env: Mapping[str, str] = os.environ) -> CpuParts | None:
    """A CpuParts for the calling thread when `env` asks for them (QUADSCOUT_CPU_PARTS=1), else None."""
    return CpuParts() if env.get(PARTS_ENV, "") not in ("", "0") else None
