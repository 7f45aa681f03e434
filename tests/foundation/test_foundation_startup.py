"""Start-up and stopping, with real processes: every service starts at once and is said as it comes up; one that
dies at start-up is shown with its last lines; Ctrl-C while the stack starts stops everything at once; and
`quadscout explore` takes a free router port of its own (a port given that is in use is a clear error)."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from ..conftest import REPO, endpoint_overrides, free_port, quadscout_cmd, run_quadscout
from .test_foundation_stack import Stack

pytestmark = pytest.mark.integration


def processes_with(tag: str) -> list[str]:
    """Service processes whose command line holds `tag` (a stack's router port)."""
    out = subprocess.run(["ps", "-ewwo", "pid,args"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "quadscout.services." in line and tag in line]


def sets(*overrides: str) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


@pytest.mark.timeout(90)
def test_up_starts_every_service_at_once_and_says_each_as_it_comes_up(port) -> None:
    s = Stack(port)
    try:
        s.wait_for("all 2 services up in", timeout=60)
        out = "\n".join(s.lines)
        assert "starting demo_talker, demo_listener" in out
        for name in ("demo_talker", "demo_listener"):
            assert re.search(rf"{name} is up \(pid \d+, \d+\.\d s, \d+\.\d s CPU\)", out), out
    finally:
        assert s.stop() == 0
    assert processes_with(s.tag) == []


@pytest.mark.timeout(120)
def test_a_service_that_dies_at_start_up_is_shown_with_its_last_lines(port, tmp_path) -> None:
    """A broken install (pybullet that fails to import): what a check before the start cannot see."""
    (tmp_path / "pybullet.py").write_text('raise ImportError("pybullet is broken in this test")\n')
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    out = run_quadscout("up", *sets(*endpoint_overrides(port), 'stack.services=["sim"]', 'stack.required=["sim"]'),
                        timeout=100, env=env)
    assert out.returncode == 1, out.stdout + out.stderr
    head, sep, tail = out.stdout.partition("sim exited with code 1 before it came up; its last lines:")
    assert sep, out.stdout
    assert "pybullet is broken in this test" in tail  # the reason, which used to be only in sim.log
    assert "see its output above" not in out.stdout
    assert processes_with(f"127.0.0.1:{port}") == []


@pytest.mark.timeout(60)
def test_ctrl_c_three_seconds_into_up_stops_everything_within_five_seconds(port) -> None:
    """The default stack (eight services, seconds of imports and warm-ups each): interrupted while it starts."""
    proc = subprocess.Popen(quadscout_cmd("up", *sets(*endpoint_overrides(port))), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    tag = f"127.0.0.1:{port}"
    try:
        end = time.monotonic() + 20
        while len(processes_with(tag)) < 8 and time.monotonic() < end:  # all eight started at once
            time.sleep(0.1)
        assert len(processes_with(tag)) == 8
        time.sleep(max(0.0, 3.0 - (time.monotonic() - (end - 20))))
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)  # what a terminal's Ctrl-C sends the supervisor (the services have
        proc.wait(timeout=5.0)           # sessions of their own, so only the supervisor gets it)
        while processes_with(tag) and time.monotonic() - t0 < 5.0:
            time.sleep(0.05)
        assert processes_with(tag) == [], f"still running {time.monotonic() - t0:.1f} s after Ctrl-C"
        out = proc.stdout.read()
        assert "interrupted while starting" in out or "all 8 services up" in out, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for line in processes_with(tag):
            os.kill(int(line.split()[0]), signal.SIGKILL)


def test_explore_with_a_port_in_use_is_a_clear_error_before_anything_starts(tmp_path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = run_quadscout("explore", "--port", str(port), "--out", str(tmp_path / "run"), timeout=30)
    assert out.returncode == 2, out.stdout + out.stderr
    assert f"tcp/127.0.0.1:{port} is already in use" in out.stderr and "--port" in out.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_two_explores_started_at_once_both_complete_each_on_its_own_port(tmp_path) -> None:
    """Same vehicle name, same config, no port given: each takes a free one, so the two never meet."""
    def explore(name: str, results: dict) -> None:
        cmd = quadscout_cmd("explore", "--map", "map1", "--out", str(tmp_path / name), "--timeout", "500",
                            *sets("mission.time_limit=6"))
        results[name] = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=560)

    results: dict = {}
    threads = [threading.Thread(target=explore, args=(n, results)) for n in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ports = set()
    for name in ("a", "b"):
        out = results[name]
        report = json.loads((tmp_path / name / "report.json").read_text())
        assert report["landed"] and report["mission_phase"] == "Landed", (out.stdout, out.stderr)
        stack_log = (tmp_path / name / "stack.log").read_text()
        ports |= set(re.findall(r"router listening on tcp/127\.0\.0\.1:(\d+)", stack_log))
        # each service said as it came up, then the stack
        assert re.search(r"^  sim up \(\d+\.\d s\)$", out.stdout, re.M) and "stack up in" in out.stdout, out.stdout
    assert len(ports) == 2 and "7447" not in ports


def test_waiting_for_a_producer_that_has_not_reported_says_so(tmp_path) -> None:
    """"waiting for sim: no progress past t=-inf" read as what it is: the sim has not reported yet."""
    code = ("import logging, time\n"
            "from quadscout.common.config import load_config\n"
            "from quadscout.common.node import Node\n"
            "from tests.conftest import router_at\n"
            f"ep = 'tcp/127.0.0.1:{free_port()}'\n"
            "logging.basicConfig(level=logging.WARNING)\n"
            "with router_at(ep):\n"
            "    cfg = load_config(None, [f'zenoh.connect=[\"{ep}\"]', 'stack.stall_timeout=0.5'])\n"
            "    node = Node('sensors', cfg)\n"
            "    node.subscribe('sim/truth', lambda m: None)\n"
            "    end = time.monotonic() + 1.5\n"
            "    while time.monotonic() < end:\n"
            "        node.spin_once(0.05)\n"
            "    node.close()\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "waiting for sim, which has not reported any progress yet (not up yet)" in out.stderr
    assert "t=-inf" not in out.stderr
