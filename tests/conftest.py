"""Shared test helpers: free ports, a stack config on its own port, process clean-up."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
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



def wait_until(pred, timeout: float, what: str, period: float = 0.05):
    """pred()'s first true value, asked every `period` s; an AssertionError naming `what` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(period)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")

@pytest.fixture
def port() -> int:
    return free_port()


def quadscout_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "quadscout.cli", *args]


def run_quadscout(*args: str, timeout: float = 120.0, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """`quadscout ARGS` as a process, its output captured (`env`: its environment, default this one's). The
    bound is generous: on a loaded machine Python's start-up and imports alone can take tens of seconds."""
    return subprocess.run(quadscout_cmd(*args), cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)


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


def stack_config(tmp_path: Path, body: str) -> tuple[Path, str]:
    """Write tmp_path/stack.toml: `body` (TOML sections) and a [zenoh] section on a free port of its own.
    Returns (the file, the router endpoint)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "stack.toml"
    path.write_text(body + f"[zenoh]\nconnect = ['{ep}']\nrouter_listen = ['{ep}']\n")
    return path, ep


@contextlib.contextmanager
def router_at(ep: str):
    """A Zenoh router listening on `ep` for as long as the block runs."""
    import zenoh

    from quadscout.common.bus import zenoh_config
    from quadscout.common.config import ZenohParams

    router = zenoh.open(zenoh_config(ZenohParams(), mode="router", connect=[], listen=[ep]))
    try:
        yield router
    finally:
        router.close()


def start_service(name: str, cfg_path: Path, log_path: Path) -> subprocess.Popen:
    """`python -m quadscout.services.<name> --config cfg_path`, its stderr (the log) into log_path."""
    with open(log_path, "w") as log:  # the child keeps its own copy of the descriptor
        return subprocess.Popen([sys.executable, "-m", f"quadscout.services.{name}", "--config", str(cfg_path)],
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=log)


def stop_process(proc: subprocess.Popen, grace: float = 10.0) -> None:
    """SIGINT, then SIGKILL after `grace` s; waits (bounded) for it to be gone."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)
