"""Two hosts, tested here (issue 18, item 5): two network namespaces joined by a veth pair, the vehicle side (sim,
sensors, flight) behind one router and the ground side (estimator, navigation, mapper, metrics, mission) behind
another, the routers linked over mutual TLS with the stack's shared credentials (docs/deployment.md).

The split runs on wall time (lockstep off, rtf 1), as a vehicle and its ground station do: a link cut is real
time lost. map1 is flown to completion, and at t = 50 s the link is cut for 2 s: the vehicle must hold a hover
within 0.5 s (flight loses the ground's pose, commands zero velocity, the vehicle stops), resume when the link
returns, and the mission complete. Needs root and `ip netns` (CI runs as root); skipped, saying why, elsewhere.
About 4 min of wall time (a 150 s mission at real time): behind the `kill` marker with the kill matrix.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from quadscout.common import access
from quadscout.credentials import make_tls

from ..conftest import REPO, free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.kill]

CUT_AT = 50.0  # s of sim time
CUT_FOR = 2.0  # wall s
VEHICLE = ["sim", "sensors", "flight"]
GROUND = ["estimator", "navigation", "mapper", "metrics", "mission"]


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    cmd = ["ip", *(["netns", "exec", ns, "ip"] if ns else []), *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=30)


def namespaces_unavailable() -> str:
    """Why this machine cannot make network namespaces ('' when it can)."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    probe = f"qsprobe{os.getpid()}"
    out = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if out.returncode != 0:
        return f"`ip netns add` failed: {out.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


@pytest.fixture
def two_hosts():
    """Namespaces qsv<pid> (vehicle, 10.77.N.1) and qsg<pid> (ground, 10.77.N.2) joined by a veth pair; removed
    afterwards. Yields (vehicle ns, ground ns, vehicle address, the vehicle's veth)."""
    why = namespaces_unavailable()
    if why:
        pytest.skip(f"two-host test skipped: {why}")
    tag = str(os.getpid() % 100000)
    v, g = f"qsv{tag}", f"qsg{tag}"
    veth_v, veth_g = f"qv{tag}", f"qg{tag}"
    net = f"10.77.{os.getpid() % 250 + 1}"
    try:
        _ip("netns", "add", v)
        _ip("netns", "add", g)
        _ip("link", "add", veth_v, "type", "veth", "peer", "name", veth_g)
        _ip("link", "set", veth_v, "netns", v)
        _ip("link", "set", veth_g, "netns", g)
        for ns, dev, addr in ((v, veth_v, f"{net}.1/24"), (g, veth_g, f"{net}.2/24")):
            _ip("addr", "add", addr, "dev", dev, ns=ns)
            _ip("link", "set", dev, "up", ns=ns)
            _ip("link", "set", "lo", "up", ns=ns)
        yield v, g, f"{net}.1", veth_v
    finally:
        for ns in (v, g):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _up(ns: str, services: list[str], sets: list[str], log: Path) -> subprocess.Popen:
    args = ["ip", "netns", "exec", ns, sys.executable, "-m", "quadscout.cli", "up", "configs/default.toml"]
    for o in [f"supervisor.services={json.dumps(services)}", *sets]:
        args += ["--set", o]
    with open(log, "w") as fh:
        return subprocess.Popen(args, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(40)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def _records(path: Path) -> list[dict]:
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            with contextlib.suppress(ValueError):
                out.append(json.loads(line))
    return out


@pytest.mark.timeout(1500)
def test_two_hosts_over_tls_fly_map1_and_ride_out_a_link_cut(tmp_path, two_hosts) -> None:
    v_ns, g_ns, v_addr, v_dev = two_hosts
    creds = access.make_credentials(tmp_path / "creds", access.roles([*VEHICLE, *GROUND]))
    make_tls(creds, [v_addr])
    v_port, g_port, link_port = free_port(), free_port(), free_port()
    run_dir = tmp_path / "run"
    common = ["stack.lockstep=false", 'stack.rtf="1"', f'zenoh.credentials_dir="{creds}"',
              f'zenoh.tls_root_ca="{creds / "ca.pem"}"', f'zenoh.tls_certificate="{creds / "router.pem"}"',
              f'zenoh.tls_private_key="{creds / "router.key"}"', "supervisor.start_timeout=300",
              f'metrics.out_dir="{run_dir}"']
    vehicle = _up(v_ns, VEHICLE, [*common, f'stack.state_dir="{tmp_path / "vehicle-state"}"',
                                  f'zenoh.router_listen=["tcp/127.0.0.1:{v_port}", "tls/{v_addr}:{link_port}"]',
                                  f'zenoh.connect=["tcp/127.0.0.1:{v_port}"]', 'stack.required=["sim", "sensors", "flight"]'],
                  tmp_path / "vehicle.log")
    ground = _up(g_ns, GROUND, [*common, f'stack.state_dir="{tmp_path / "ground-state"}"',
                                f'zenoh.router_listen=["tcp/127.0.0.1:{g_port}"]',
                                f'zenoh.connect=["tcp/127.0.0.1:{g_port}"]',
                                f'zenoh.router_connect=["tls/{v_addr}:{link_port}"]',
                                'stack.required=["estimator", "navigation", "mapper", "mission"]'],
                 tmp_path / "ground.log")
    obs_path = tmp_path / "vehicle-side.jsonl"
    observer = subprocess.Popen(["ip", "netns", "exec", v_ns, sys.executable, str(REPO / "tests/e2e/netns_observer.py"),
                                 f"tcp/127.0.0.1:{v_port}", str(creds / "reader.json"), str(obs_path)], cwd=REPO,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    cut = restored = None
    report = None
    try:
        deadline = time.monotonic() + 1200
        offset, newest = 0, -1.0
        while time.monotonic() < deadline and cut is None:  # fly until t = CUT_AT, then cut the link
            assert vehicle.poll() is None and ground.poll() is None, "a supervisor stopped"
            if obs_path.exists():  # only what was appended since the last look: the cut is due at t = CUT_AT
                with obs_path.open() as fh:
                    fh.seek(offset)
                    chunk = fh.read()
                complete = chunk[: chunk.rfind("\n") + 1]
                offset += len(complete.encode())
                for line in complete.splitlines():
                    if '"sim/truth"' in line:
                        newest = max(newest, json.loads(line)["t"])
            if newest >= CUT_AT:
                _ip("link", "set", v_dev, "down", ns=v_ns)
                cut = time.monotonic()
                time.sleep(CUT_FOR)
                _ip("link", "set", v_dev, "up", ns=v_ns)
                restored = time.monotonic()
            time.sleep(0.05)
        assert cut is not None, "the mission never reached the cut"
        while time.monotonic() < deadline:
            p = run_dir / "report.json"
            if p.exists():
                with contextlib.suppress(ValueError):
                    rep = json.loads(p.read_text())
                    if rep["run"]["written_on"] != "partial":
                        report = rep
                        break
            assert vehicle.poll() is None and ground.poll() is None, "a supervisor stopped"
            time.sleep(0.5)
    finally:
        _stop(ground)
        _stop(vehicle)
        _stop(observer)
    logs = "\n".join(f"--- {n}\n" + "\n".join((tmp_path / f"{n}.log").read_text(errors="replace").splitlines()[-25:])
                     for n in ("vehicle", "ground"))
    assert report is not None, logs
    recs = _records(obs_path)
    truth = [r for r in recs if r["key"] == "sim/truth"]
    during = [r for r in truth if cut + 0.5 <= r["wall"] <= restored]
    status = [r for r in recs if r["key"] == "flight/status" and cut <= r["wall"] <= restored]
    cmds = [r for r in recs if r["key"] == "cmd/vel" and cut + 0.5 <= r["wall"] <= restored]
    assert during and status and cmds, f"the vehicle side saw nothing during the cut\n{logs}"
    timeline = [(round(r["wall"] - cut, 2), r["t"], round(r.get("v", 0.0), 3)) for r in truth
                if cut - 0.2 <= r["wall"] <= restored + 1.0][::10]
    # the vehicle side went on at real time while the link was down (a congested link never blocks a publisher)
    gaps = [b["wall"] - a["wall"] for a, b in zip(truth, truth[1:], strict=False) if cut <= a["wall"] <= restored]
    assert max(gaps) < 0.25, f"the vehicle side stalled {max(gaps):.2f} s during the cut: {timeline}"
    # within 0.5 s: flight knows it has lost the ground's pose and commands a hover ...
    first_stale = next((r["wall"] - cut for r in status if r["stale"]), math.inf)
    assert first_stale < 0.5, f"flight noticed the lost pose {first_stale:.2f} s after the cut: {timeline}"
    assert max(math.hypot(r["vx"], r["vy"]) for r in cmds) < 1e-6, "a horizontal command during the cut"
    # ... and the vehicle holds it: slowing to a stop, armed, at its altitude, not drifting away
    end = [r for r in during if r["wall"] >= restored - 0.5]
    assert end and max(r["v"] for r in end) < 0.15, timeline
    assert all(r["armed"] and abs(r["z"] - during[0]["z"]) < 0.15 for r in during), logs
    drift = math.dist((during[0]["x"], during[0]["y"]), (during[-1]["x"], during[-1]["y"]))
    assert drift < 0.5, f"drifted {drift:.2f} m while the link was down"
    print(f"two hosts: cut at t={during[0]['t'] - 0.5:.2f} s for {restored - cut:.2f} s wall; flight hovering "
          f"{first_stale:.2f} s after the cut; speed at the end of the cut {max(r['v'] for r in end):.3f} m/s, drift "
          f"{drift:.2f} m; mission success {report['mission_success']}, coverage {report['coverage']['final']:.3f}, "
          f"collisions {report['collisions']['count']}, t {report['t']:.1f} s")
    # the link came back, the mission went on and completed
    assert report["mission_success"] and report["landed"], f"{report['end_reason']}\n{logs}"
    assert report["coverage"]["final"] >= 0.95 and report["collisions"]["count"] == 0, logs
    assert truth[-1]["t"] > CUT_AT + 20, "the vehicle side stopped after the cut"
    assert f"tls/{v_addr}:{link_port}" in (tmp_path / "vehicle.log").read_text()  # the routers' link was TLS
