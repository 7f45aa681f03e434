"""The debug tools as a newcomer meets them (issue 22 items 2, 4, 5, 6): no router, a topic nobody
publishes, a message typed by hand, the rates of a stack faster than real time. Each runs the command, with a
time limit, and checks what it prints and its exit code."""

from __future__ import annotations

import json
import re
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from quadscout import cli
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import ZenohParams
from quadscout.debug import rate_line

from ..conftest import REPO, free_port, quadscout_cmd, router_at, run_quadscout

pytestmark = pytest.mark.integration

LIMIT = 90.0  # s for one command, on a loaded machine (most of it Python's start-up)


@pytest.fixture
def router():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with router_at(ep):
        session = zenoh.open(zenoh_config(ZenohParams(), mode="client", connect=[ep]))
        try:
            yield ep, session
        finally:
            session.close()


class Publishing:
    """A thread that publishes `make(i)` on `key` every `period` wall seconds until stopped."""

    def __init__(self, session: zenoh.Session, key: str, make, period: float) -> None:
        self.pub = session.declare_publisher(key)
        self.make, self.period = make, period
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        i = 0
        while not self.stop.is_set():
            payload, enc = M.encode(self.make(i))
            self.pub.put(payload, encoding=zenoh.Encoding(enc))
            i += 1
            self.stop.wait(self.period)

    def __enter__(self) -> Publishing:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.pub.undeclare()


def sonar(i: int) -> M.Range:
    return M.Range(M.Header(0.05 * i), 1.0, 0.1, 3.0, 0.5)


# --- item 4: no router ---------------------------------------------------------------------------------

def test_every_client_tool_says_there_is_no_router_and_what_to_do(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"  # nothing listens here
    (tmp_path / "run.mcap").write_bytes(b"")
    commands = {
        "list": ["list"], "echo": ["echo", "sensor/scan"], "hz": ["hz", "sensor/scan", "--duration", "1"],
        "pub": ["pub", "cmd/arm", '{"arm": true}'], "replay": ["replay", str(tmp_path / "run.mcap")],
        "record": ["record", "-o", str(tmp_path / "x.mcap"), "--duration", "1"],
        "view": ["view", "--save", str(tmp_path / "x.rrd"), "--duration", "1"],
        "map save": ["map", "save", str(tmp_path / "m"), "--timeout", "1"],
    }
    t0 = time.monotonic()
    procs = {name: subprocess.Popen(quadscout_cmd(*argv, "--connect", ep), cwd=REPO, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True) for name, argv in commands.items()}
    try:
        for name, proc in procs.items():
            _, err = proc.communicate(timeout=max(1.0, LIMIT + 60.0 - (time.monotonic() - t0)))
            assert proc.returncode in (1, 2), (name, proc.returncode, err)
            assert (f"error: no router at {ep} — is `quadscout up` (or explore) running? use --connect for "
                    "another machine") in err, (name, err)
            assert ".rs:" not in err and "Traceback" not in err, (name, err)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(5.0)


# --- item 2: a topic nobody publishes ------------------------------------------------------------------

def test_echo_of_a_topic_nobody_publishes_says_so_and_names_the_close_ones(router) -> None:
    ep, session = router
    with Publishing(session, "quadscout/uav1/sensor/sonar", sonar, 0.05):
        res = run_quadscout("echo", "sensor/sonr", "--warn-after", "1", "--timeout", "6", "--connect", ep,
                            timeout=LIMIT)
    assert res.returncode == 1, res.stderr
    assert res.stdout == ""
    err = res.stderr
    assert "WARNING: quadscout/uav1/sensor/sonr does not appear to be published yet" in err
    assert "published keys that look close: quadscout/uav1/sensor/sonar" in err
    assert "sensor/sonr is not a topic of any message schema (did you mean sensor/sonar" in err
    assert "no message on quadscout/uav1/sensor/sonr within 6 s" in err


def test_echo_with_nothing_published_at_all_says_the_stack_may_not_run(router) -> None:
    ep, _ = router
    res = run_quadscout("echo", "sensor/scan", "--warn-after", "0.5", "--timeout", "3", "--connect", ep,
                        timeout=LIMIT)
    assert res.returncode == 1
    assert "nothing at all is being published under quadscout/**: is the stack running" in res.stderr
    assert "not a topic of any message schema" not in res.stderr  # sensor/scan is one


# --- item 5: show, and pub's defaults ------------------------------------------------------------------

def show(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(["show", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.timeout(60)
def test_show_prints_the_fields_types_defaults_and_units(capsys) -> None:
    code, out, _ = show(capsys, "cmd/vel")
    assert code == 0
    assert out.startswith("VelocityCommand (version 1)") and "topics: cmd/vel, nav/velocity" in out
    rows = {line.split()[0]: line for line in out.splitlines()[5:] if line.strip()}
    assert re.match(r"vx\s+float\s+0\.0\s+m/s", rows["vx"])
    assert re.match(r"heading\s+float \(NaN/inf allowed\)\s+nan\s+nav/velocity only", rows["heading"])
    assert '"body"' in rows["header.frame"] and "sim time, s" in rows["header.stamp"]
    assert show(capsys, "velocitycommand")[1] == out  # a type name (any case) or a topic: the same table
    assert show(capsys, "quadscout/uav1/nav/velocity")[1] == out  # or a full key
    code, listing, _ = show(capsys)
    assert code == 0 and re.search(r"sensor/scan\s+LaserScan", listing)
    code, schema, _ = show(capsys, "sensor/scan", "--json")
    assert code == 0 and json.loads(schema)["title"] == "quadscout.LaserScan/1"
    code, _, err = show(capsys, "sensor/sonr")
    assert code == 2 and "did you mean sensor/sonar" in err


def test_pub_fills_the_defaults_and_names_every_missing_field_at_once(router) -> None:
    ep, session = router
    got: list[M.VelocityCommand] = []
    key = "quadscout/uav1/cmd/vel"
    sub = session.declare_subscriber(key, lambda s: got.append(
        M.decode(key, s.payload.to_bytes(), str(s.encoding))))
    try:
        res = run_quadscout("pub", "cmd/vel", '{"vx": 0.1}', "--connect", ep, timeout=LIMIT)
        end = time.monotonic() + 10.0
        while not got and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        sub.undeclare()
    assert res.returncode == 0, res.stderr
    assert "published VelocityCommand on quadscout/uav1/cmd/vel (defaults for vy=0.0, vz=0.0, yaw_rate=0.0" in res.stdout
    assert got and got[0].vx == 0.1 and got[0].vy == 0.0 and got[0].header.frame == "body"
    strict = run_quadscout("pub", "cmd/vel", '{"vx": 0.1, "vz": 0}', "--strict", "--connect", ep, timeout=LIMIT)
    assert strict.returncode == 2
    assert "VelocityCommand.{vy, yaw_rate}: missing fields" in strict.stderr  # both, in one message


# --- item 6: sim-time rates beside wall-clock ones -----------------------------------------------------

def test_hz_shows_the_sim_time_rate_from_the_stamps_beside_the_wall_rate(router) -> None:
    ep, session = router
    # a 200 Hz sensor (stamps 5 ms apart) arriving at 25 Hz of wall time: a stack at a quarter of real time
    imu = lambda i: M.ImuBatch.of([M.Imu(M.Header(0.005 * i, frame="body"), np.zeros(3), np.zeros(3))])  # noqa: E731
    with Publishing(session, "quadscout/uav1/sensor/imu", imu, 0.04):
        res = run_quadscout("hz", "sensor/imu", "--duration", "4", "--window", "40", "--connect", ep,
                            timeout=LIMIT)
    assert res.returncode == 0, res.stderr
    lines = [line for line in res.stdout.splitlines() if line.startswith("quadscout/uav1/sensor/imu:")]
    assert lines, res.stdout
    m = re.search(r"([\d.]+) Hz sim\s+([\d.]+) Hz wall", lines[-1])
    assert m, lines[-1]
    assert float(m.group(1)) == pytest.approx(200.0, rel=1e-3)  # exact: the stamps are
    assert float(m.group(2)) < 60.0  # the wall rate is the arrival rate (≤ 25 Hz; a burst cannot make 200)


def test_hz_counts_the_samples_of_a_batch_in_its_sim_time_rate() -> None:
    """sensor/imu at 200 Hz goes out as one batch of 10 samples per 50 ms report: the sim-time rate is the
    samples' (200 Hz), the wall rate the messages'."""
    from quadscout.debug import rate_line, sample_stamps

    key = "quadscout/uav1/sensor/imu"
    rows = []
    for b in range(5):
        batch = M.ImuBatch.of([M.Imu(M.Header(0.05 * b + 0.005 * (j + 1), frame="body"), np.zeros(3), np.zeros(3))
                               for j in range(10)])
        rows.append((float(b), *sample_stamps(key, *M.encode(batch))))
    a = np.asarray(rows)
    assert a[0, 1:].tolist() == pytest.approx([0.005, 0.05, 10])
    line = rate_line(key, a[:, 0], a[:, 1], a[:, 2], a[:, 3])
    assert re.search(r" 200.00 Hz sim +1.00 Hz wall", line), line


def test_rate_line_without_stamps_shows_no_sim_rate() -> None:
    wall = np.array([0.0, 0.1, 0.2, 0.3])
    assert "— Hz sim" in rate_line("k", wall, np.full(4, np.nan))
    line = rate_line("k", wall, np.array([0.0, 1.0, 2.0, 3.0]))
    assert re.search(r"1\.00 Hz sim\s+10\.00 Hz wall", line), line


def test_peek_header_reads_only_the_header() -> None:
    payload, _ = M.encode(M.LaserScan(M.Header(12.5, 7, "laser"), 0.0, 0.01, 0.1, 30.0,
                                      np.ones(1081, np.float32)))
    h = M.peek_header(payload)
    assert (h.stamp, h.seq, h.frame) == (12.5, 7, "laser")
    assert M.peek_header(b"\xc1garbage") is None and M.peek_header(json.dumps([1]).encode()) is None
