"""py-spy's view of the services (benchmarks/stack.py --py-spy RATE --top N) and per-thread CPU from /proc.

py-spy (PyPI `py-spy`, the `bench` extra) samples a process's Python threads without changing its code. Each
sample is put in one part by its innermost frame that belongs to a known file:

- work:     the service's own code (services/*, and the algorithm modules of common/: grids, geometry, ...)
- codec:    encoding and decoding messages (common/messages.py)
- zenoh:    the bus's calls into Zenoh (common/bus.py) and every frame on a Zenoh callback thread
- lockstep: the runtime around the handlers (common/node.py, lockstep.py, events.py, inbox.py, heartbeat.py)
- other:    anything else

By default py-spy counts a thread as active when the OS has it running or runnable, so on a loaded machine a
thread just woken and waiting for a core is sampled too (`--gil` samples only the thread holding the GIL,
which misses Zenoh's work outside it). The CPU split the stack benchmark reports comes from the services' own
counters (QUADSCOUT_CPU_PARTS, common/profiling.py); this is for finding the frames behind a part.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from collections import defaultdict
from pathlib import Path

TICK = os.sysconf("SC_CLK_TCK")
PARTS = ("work", "codec", "zenoh", "lockstep", "other")

RUNTIME_FILES = ("common/node.py", "common/lockstep.py", "common/events.py", "common/inbox.py",
                 "common/heartbeat.py", "common/profiling.py")
# frames that only pass a call on (a handler's node.publish is encoding and Zenoh; node.header is its work)
TRANSPARENT = ("Node.publish ", "Node.header ", "Bus.publish ")


def part_of_frame(frame: str) -> str | None:
    """The part a py-spy frame ("func (path:line)") belongs to, or None for a frame that decides nothing."""
    if frame.startswith(TRANSPARENT):
        return None
    lpar = frame.rfind(" (")
    path = frame[lpar + 2:].rsplit(":", 1)[0] if lpar >= 0 else ""
    if path.endswith("common/messages.py") or "/msgpack/" in path:
        return "codec"
    if path.endswith("common/bus.py") or "/zenoh/" in path:
        return "zenoh"
    if path.endswith(RUNTIME_FILES):
        return "lockstep"
    if "services/" in path or "common/" in path or "/numpy/" in path or "/scipy/" in path:
        return "work"
    return None


def part_of_stack(frames: list[str], thread: str) -> tuple[str, str]:
    """(part, the frame that decided it) of one sample: `frames` outermost first, on the thread `thread`."""
    if "pyo3-closure" in thread:  # a Zenoh callback thread: the hand-off into the node's inbox
        return "zenoh", "(Zenoh callback thread)"
    for frame in reversed(frames):
        part = part_of_frame(frame)
        if part is not None:
            return part, frame
    return "other", frames[-1] if frames else "?"


def thread_cpu(pid: int) -> dict[int, tuple[str, float]]:
    """tid → (thread name, CPU s) for every thread of `pid` (empty once it has gone)."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except FileNotFoundError:
        return out
    for tid in tids:
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except (FileNotFoundError, ProcessLookupError):
            continue
        name = stat[stat.find("(") + 1:stat.rfind(")")]
        fields = stat.rsplit(")", 1)[1].split()
        out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / TICK)
    return out


def is_python_thread(name: str) -> bool:
    return name.startswith("python") or name in ("heartbeat", "MainThread")


def parse_raw(text: str) -> tuple[dict[str, int], dict[tuple[str, str], int]]:
    """py-spy's raw (collapsed) output with --threads → (part → samples, (part, deciding frame) → samples)."""
    counts: dict[str, int] = defaultdict(int)
    frames_of: dict[tuple[str, str], int] = defaultdict(int)
    for line in text.splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack or not n.isdigit():
            continue
        frames = stack.split(";")
        thread = frames[0] if frames and frames[0].startswith("thread (") else ""
        part, frame = part_of_stack(frames[1:] if thread else frames, thread)
        counts[part] += int(n)
        frames_of[(part, frame)] += int(n)
    return counts, frames_of


class Sampler:
    """py-spy record on each of `pids` (name → pid) for as long as it runs: start(), then stop() → part counts."""

    def __init__(self, pids: dict[str, int], rate: int, gil: bool = False) -> None:
        self.pids, self.rate, self.gil = pids, rate, gil
        self.dir = Path(tempfile.mkdtemp(prefix="quadscout-pyspy-"))
        self.procs: dict[str, subprocess.Popen] = {}
        self.cpu = 0.0  # CPU s py-spy itself used (it competes for the same cores)

    @staticmethod
    def available() -> str | None:
        return shutil.which("py-spy")

    def start(self) -> None:
        exe = self.available()
        for name, pid in self.pids.items():
            self.procs[name] = subprocess.Popen(
                [exe, "record", "--pid", str(pid), "--rate", str(self.rate), "--format", "raw", "--threads",
                 "--nonblocking", *(["--gil"] if self.gil else []), "--output", str(self.dir / f"{name}.txt")],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def stop(self) -> dict[str, tuple[dict[str, int], dict[tuple[str, str], int]]]:
        for p in self.procs.values():
            self.cpu += sum(c for _, c in thread_cpu(p.pid).values())
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        out = {}
        for name, p in self.procs.items():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
            f = self.dir / f"{name}.txt"
            out[name] = parse_raw(f.read_text()) if f.exists() else ({}, {})
        shutil.rmtree(self.dir, ignore_errors=True)
        return out
