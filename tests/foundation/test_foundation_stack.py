"""`quadscout up` on the demo stack, with real processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import msgpack
import pytest
import zenoh

from quadscout.common import messages as M
from quadscout.common.access import find_credential
from quadscout.common.bus import zenoh_config
from quadscout.common.config import load_config

from ..conftest import REPO, endpoint_overrides, quadscout_cmd, run_quadscout

pytestmark = pytest.mark.integration


def children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-ewwo", "pid,ppid,args"], capture_output=True, text=True).stdout
    return [int(line.split()[0]) for line in out.splitlines()[1:]
            if line.split()[1] == str(pid) and "services." in line]


def services_running(tag: str) -> list[str]:
    out = subprocess.run(["ps", "-ewwo", "pid,args"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "quadscout.services.demo_" in line and tag in line]


class Stack:
    """`quadscout up configs/demo.toml` on its own port, output collected."""

    def __init__(self, port: int, *extra: str) -> None:
        self.port = port
        self.tag = f"127.0.0.1:{port}"
        sets = [a for o in endpoint_overrides(port) for a in ("--set", o)]
        self.proc = subprocess.Popen(quadscout_cmd("up", "configs/demo.toml", *sets, *extra), cwd=REPO,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.lines: list[str] = []

    def wait_for(self, text: str, timeout: float = 120.0) -> None:  # bounds for a loaded machine
        end = time.monotonic() + timeout
        os.set_blocking(self.proc.stdout.fileno(), False)
        while time.monotonic() < end:
            line = self.proc.stdout.readline()
            if line:
                self.lines.append(line.rstrip())
                if text in line:
                    return
            else:
                if self.proc.poll() is not None:
                    break
                time.sleep(0.05)
        raise AssertionError(f"no {text!r} in the supervisor output:\n" + "\n".join(self.lines))

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=30)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)


def tool(port: int, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return run_quadscout(*args, "--connect", f"tcp/127.0.0.1:{port}", timeout=timeout)


@pytest.fixture
def demo(port):
    s = Stack(port)
    s.wait_for("demo_listener is up")
    yield s
    s.stop()
    assert not services_running(s.tag)


def test_up_brings_the_services_up_and_echo_decodes(demo) -> None:
    out = tool(demo.port, "echo", "sensor/sonar", "--once", "--json", "--timeout", "10")
    assert out.returncode == 0, out.stderr
    msg = json.loads(out.stdout.splitlines()[0])
    assert msg["type"] == "Range" and msg["key"] == "quadscout/uav1/sensor/sonar"
    assert 0.7 <= msg["range"] <= 1.3
    listed = tool(demo.port, "list", "--wait", "2.5")
    assert "demo_talker" in listed.stdout and "demo_listener" in listed.stdout, listed.stdout


def test_a_killed_service_is_restarted(demo) -> None:
    pids = children_of(demo.proc.pid)
    assert len(pids) == 2
    victim = next(p for p in pids if any("demo_listener" in line for line in services_running(str(p))))
    os.kill(victim, signal.SIGKILL)
    demo.wait_for("demo_listener restarted")
    out = tool(demo.port, "echo", "metrics/demo", "--once", "--timeout", "15")
    assert out.returncode == 0 and "MetricsReport" in out.stdout


def test_ctrl_c_leaves_no_process_behind(port) -> None:
    s = Stack(port)
    s.wait_for("demo_listener is up")
    assert len(services_running(s.tag)) == 2
    assert s.stop() == 0
    assert services_running(s.tag) == []


def test_killing_the_supervisor_kills_the_children(port) -> None:
    s = Stack(port)
    s.wait_for("demo_listener is up")
    os.kill(s.proc.pid, signal.SIGKILL)
    s.proc.wait(timeout=10)
    end = time.monotonic() + 10
    while services_running(s.tag) and time.monotonic() < end:
        time.sleep(0.1)
    assert services_running(s.tag) == []


def test_garbage_on_a_services_key_is_counted_and_survived(demo) -> None:
    cfg = load_config("configs/demo.toml", endpoint_overrides(demo.port))
    # a client, as the tools are: its puts go through the router, which knows the subscriber at once (a new
    # peer would first have to learn of it). With the key's owner's credential: only the owner may publish it
    # (test_an_unauthenticated_client_is_refused_and_a_reader_cannot_publish).
    owner = find_credential(cfg.zenoh.connect[0], "demo_talker")
    assert owner is not None and oct(owner.stat().st_mode & 0o777) == "0o600"
    session = zenoh.open(zenoh_config(cfg.zenoh, mode="client", credential=str(owner)))
    key = "quadscout/uav1/sensor/sonar"
    for payload, enc in [(b"\x00\xffnot msgpack", M.Range.ENCODING),
                         (msgpack.packb({"range": "far"}), M.Range.ENCODING),
                         (msgpack.packb([1, 2, 3]), "application/msgpack;quadscout.Range/9")]:
        session.put(key, payload, encoding=zenoh.Encoding(enc))
    hb_key = "quadscout/uav1/status/demo_listener"
    got: list[M.Heartbeat] = []
    sub = session.declare_subscriber(hb_key, lambda s: got.append(
        M.decode(hb_key, s.payload.to_bytes(), str(s.encoding))))
    end = time.monotonic() + 15
    while time.monotonic() < end and not (got and got[-1].decode_errors.get(key, 0) >= 3):
        time.sleep(0.1)
    sub.undeclare()
    session.close()
    assert got and got[-1].decode_errors.get(key) == 3
    assert got[-1].counters.get("ranges", 0) > 0
    assert "demo_listener exited" not in "\n".join(demo.lines)


def test_pub_validates_and_sends(demo) -> None:
    bad = tool(demo.port, "pub", "cmd/vel", '{"vx": "fast"}')
    assert bad.returncode == 2 and "VelocityCommand" in bad.stderr
    ok = tool(demo.port, "pub", "cmd/arm", '{"arm": true}')
    assert ok.returncode == 0 and "ArmCommand" in ok.stdout


def test_a_bad_config_is_a_clear_error(tmp_path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[stack]\nservices = ['demo_talker']\nrtf = 'warp'\n")
    out = run_quadscout("up", str(p))
    assert out.returncode == 2 and "stack.rtf" in out.stderr and str(p) in out.stderr


def test_a_service_that_never_comes_up_is_named(port, tmp_path) -> None:
    s = Stack(port, "--set", "demo_talker.rate=-1")
    assert s.proc.wait(timeout=30) == 2  # the config error is caught before anything starts
    out = s.proc.stdout.read()
    assert "demo_talker.rate" in out


def test_an_unauthenticated_client_is_refused_and_a_reader_cannot_publish(demo) -> None:
    cfg = load_config("configs/demo.toml", endpoint_overrides(demo.port))
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(cfg.zenoh, mode="client"))  # no credential: refused at connection
    reader = str(find_credential(cfg.zenoh.connect[0], "reader"))
    observer = zenoh.open(zenoh_config(cfg.zenoh, mode="client", credential=reader))
    forger = zenoh.open(zenoh_config(cfg.zenoh, mode="client", credential=reader))
    key = "quadscout/uav1/sensor/sonar"
    got: list[float] = []
    sub = observer.declare_subscriber(key, lambda s: got.append(
        M.decode(key, s.payload.to_bytes(), str(s.encoding)).range))
    end = time.monotonic() + 10
    while not got and time.monotonic() < end:  # the reader reads
        time.sleep(0.05)
    assert got
    forged = M.Range(M.Header(0.0, 0, "sonar"), 99.0, 0.03, 200.0, 0.5)
    payload, enc = M.encode(forged)
    for _ in range(20):  # dropped by the router: not the reader's key (its own session would see them)
        forger.put(key, payload, encoding=zenoh.Encoding(enc))
        time.sleep(0.02)
    time.sleep(1.0)
    sub.undeclare()
    n = len(got)
    observer.close()
    forger.close()
    assert n > 20 and 99.0 not in got
