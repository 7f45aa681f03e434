"""Fixtures of the sweep tests: the smoke sweep flown on the local backend (interrupted, then resumed), which
the resume test checks and the Ray test compares against."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from ..conftest import REPO, quadscout_cmd, wait_until
from .sweep_helpers import SMOKE, SMOKE_RUNS, mission_processes


@dataclass
class SmokeLocal:
    out: Path
    work: Path
    first: subprocess.CompletedProcess  # the run interrupted with SIGINT
    first_wall: float
    seed0_record: bytes  # mission.json of the mission the first run completed
    after_interrupt: list[str]  # run folders right after the interrupt
    leftover: list[int]  # mission processes still alive 5 s after the interrupted sweep exited
    resumed: subprocess.CompletedProcess


def _ctrl_c_reaches_it() -> None:
    """In the child: SIGINT as a terminal's Ctrl-C gives it. A test runner started in the background (nohup,
    `&`) has SIGINT ignored, every child inherits that, and Python then never raises KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="session")
def smoke_local(tmp_path_factory) -> SmokeLocal:
    """sweeps/smoke.toml on the local pool, one mission at a time: SIGINT (Ctrl-C) once the first mission
    has its result and the second is in flight, then the same command with --resume."""
    base = tmp_path_factory.mktemp("smoke-local")
    out, work = base / "out", base / "work"
    cmd = quadscout_cmd("experiment", "--sweep", str(SMOKE), "--out", str(out), "--jobs", "1",
                        "--work-dir", str(work))
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, preexec_fn=_ctrl_c_reaches_it)
    try:
        wait_until(lambda: (out / "runs" / SMOKE_RUNS[0] / "mission.json").exists(), 400, "the first mission")
        # the second mission's stack is up and flying
        wait_until(lambda: any((w / "run" / "stack.log").exists() for w in work.glob(f"{SMOKE_RUNS[1]}-*")), 120,
                   "the second mission to start")
        time.sleep(3.0)
        proc.send_signal(signal.SIGINT)
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    first = subprocess.CompletedProcess(cmd, proc.returncode, stdout, "")
    first_wall = time.monotonic() - t0
    after = sorted(p.name for p in (out / "runs").iterdir() if not p.name.startswith("."))
    time.sleep(5.0)
    leftover = mission_processes(str(work))
    record = (out / "runs" / SMOKE_RUNS[0] / "mission.json").read_bytes()
    resumed = subprocess.run([*cmd, "--resume"], cwd=REPO, capture_output=True, text=True, timeout=600)
    return SmokeLocal(out, work, first, first_wall, record, after, leftover, resumed)
