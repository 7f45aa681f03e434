"""Shared test helpers: free ports, a stack config on its own port, process clean-up."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint_overrides(port: int) -> list[str]:
    ep = f'["tcp/127.0.0.1:{port}"]'
    return [f"zenoh.router_listen={ep}", f"zenoh.connect={ep}"]


@pytest.fixture
def port() -> int:
    return free_port()


def quadscout_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "quadscout.cli", *args]


def run_quadscout(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(quadscout_cmd(*args), cwd=REPO, capture_output=True, text=True, timeout=timeout)


def drive_sim(sim, until: float, dt: float, publish, deadline: float) -> None:
    """Act as the sim in lockstep: call publish(t) at t = 0, dt, 2 dt … until, never beyond `sim`'s watermark.

    `sim` is a common.node.Node named "sim" that tracks the services under test; publish(t) publishes what
    the sim would at t and reports the progress. Fails if the stack stops moving for `deadline` wall s.
    """
    import time

    t, end = 0.0, time.monotonic() + deadline
    publish(0.0)
    while t < until - 1e-9:
        assert time.monotonic() < end, f"sim stuck at t={t} waiting on {sim.waiting_on()}"
        sim.pump()
        if t + dt > sim.watermark() + 1e-9:
            sim.wait(0.05)
            continue
        t = round(t + dt, 9)
        publish(t)
