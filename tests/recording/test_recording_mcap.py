"""`quadscout record` on a live demo stack, then `quadscout replay` of the file into a subscriber."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from quadscout.common import messages as M
from quadscout.common.bus import open_session, zenoh_config
from quadscout.common.config import load_config
from quadscout.common.messages import json_schema
from quadscout.recording import schema_name
from quadscout.replay import is_latched, parse_rate

from ..conftest import REPO, endpoint_overrides, free_port, quadscout_cmd, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SONAR = "quadscout/uav1/sensor/sonar"
CLOCK = "quadscout/uav1/sim/clock"


def open_router(port: int) -> zenoh.Session:
    cfg = load_config("configs/demo.toml", endpoint_overrides(port), check_services=False)
    return zenoh.open(zenoh_config(cfg.zenoh, mode="router", connect=[], listen=cfg.zenoh.router_listen))


def client(port: int) -> zenoh.Session:
    """A tool's session: with the reader credential a `quadscout up` stack registered for this port, if any."""
    cfg = load_config("configs/demo.toml", endpoint_overrides(port), check_services=False)
    return open_session(cfg.zenoh, tool=True)


class Collector:
    def __init__(self, session: zenoh.Session, expr: str = "quadscout/**") -> None:
        self.items: list[tuple[float, str, bytes, str]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(expr, self.on_sample)

    def on_sample(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.items.append((time.monotonic(), str(s.key_expr), s.payload.to_bytes(), str(s.encoding)))

    def of(self, key: str) -> list:
        with self.lock:
            return [i for i in self.items if i[1] == key]


def read_mcap(path: Path) -> tuple[list, dict, object]:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(sch, ch, m) for sch, ch, m in reader.iter_messages(log_time_order=True)]
        meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
    return msgs, meta, summary


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """Record a live demo stack: 3 s with --duration, and a second file stopped by SIGINT."""
    tmp = tmp_path_factory.mktemp("rec")
    port = free_port()
    sets = [a for o in endpoint_overrides(port) for a in ("--set", o)]
    stack = subprocess.Popen(quadscout_cmd("up", "configs/demo.toml", *sets), cwd=REPO, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        probe = client_when_up(port)
        col = Collector(probe, SONAR)
        wait_until(lambda: len(col.of(SONAR)) > 3, 40.0, "the demo stack's sonar")
        probe.close()
        out = tmp / "run.mcap"
        ep = f"tcp/127.0.0.1:{port}"
        rec = subprocess.run(quadscout_cmd("record", "-o", str(out), "sensor/sonar", "sim/clock", "metrics/**",
                                           "--connect", ep, "--duration", "3"),
                             cwd=REPO, capture_output=True, text=True, timeout=120)
        assert rec.returncode == 0, rec.stderr
        # SIGINT: stops cleanly, file finalised
        out2 = tmp / "sigint.mcap"
        p = subprocess.Popen(quadscout_cmd("record", "-o", str(out2), "--connect", ep), cwd=REPO,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        # SIGINT once it records (its "recording …" line), not after a fixed time: under load its start-up
        # alone can take longer, and an interrupt during the imports is not what this checks
        before: list[str] = []
        for line in iter(p.stderr.readline, ""):  # bounded by the test's timeout; ends at EOF if it dies
            if line.startswith("recording "):
                break
            before.append(line)
        else:
            raise AssertionError("record exited before recording:\n" + "".join(before))
        time.sleep(1.0)  # let some messages in
        p.send_signal(signal.SIGINT)
        _, rest = p.communicate(timeout=60)
        err = "".join(before) + line + rest
        assert p.returncode == 0, err
        assert "wrote" in err
    finally:
        stack.send_signal(signal.SIGINT)
        try:
            stack.wait(timeout=60)
        except subprocess.TimeoutExpired:
            stack.kill()
            stack.wait(timeout=5)
    return tmp


def client_when_up(port: int, timeout: float = 30.0) -> zenoh.Session:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return client(port)
        except (zenoh.ZError, ConnectionError):  # the stack is not up yet (or has not registered its credentials)
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_record_writes_a_standard_mcap_with_decodable_messages(recorded):
    msgs, meta, summary = read_mcap(recorded / "run.mcap")
    topics = {ch.topic for _, ch, _ in msgs}
    assert {SONAR, CLOCK} <= topics
    assert "quadscout/uav1/metrics/demo" in topics  # the listener's running mean, through metrics/**
    assert not any("/status/" in t for t in topics)  # only the keys asked for
    n_sonar = sum(1 for _, ch, _ in msgs if ch.topic == SONAR)
    assert 40 <= n_sonar <= 100  # 20 Hz for 3 s
    assert summary.statistics.message_count == len(msgs)
    assert meta["quadscout"]["vehicle"] == "uav1"
    last_log = 0
    for sch, ch, m in msgs:
        enc = ch.metadata["encoding"]
        assert ch.message_encoding == "msgpack"
        msg = M.decode(ch.topic, m.data, enc)  # every message decodes with its recorded encoding
        assert sch.name == schema_name(type(msg)) == f"quadscout.{msg.TYPE}/1"
        assert sch.encoding == "jsonschema"
        assert set(json.loads(sch.data)["properties"]) == {n for n, _, _ in type(msg)._FIELDS}
        assert m.publish_time == round(msg.header.stamp * 1e9)
        assert m.sequence == msg.header.seq
        assert m.log_time >= last_log  # receive wall time, ns since the epoch
        last_log = m.log_time
        assert abs(m.log_time * 1e-9 - time.time()) < 300
    sonar = [M.decode(SONAR, m.data, ch.metadata["encoding"]) for _, ch, m in msgs if ch.topic == SONAR]
    stamps = [s.header.stamp for s in sonar]
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] == pytest.approx(2.95, abs=0.3)
    assert all(0.7 < s.range < 1.3 for s in sonar)  # the talker's 1 m ± 0.2 m sine


def test_a_second_mcap_implementation_reads_it(recorded):
    """Rerun's MCAP reader (Rust, independent of the `mcap` Python library) opens the file too."""
    from rerun.chunk import McapReader

    msgs, _, _ = read_mcap(recorded / "run.mcap")
    info = McapReader(str(recorded / "run.mcap")).info()
    assert info.library == "quadscout record" and info.message_count == len(msgs)
    assert info.statistics_present and info.summary_source == "embedded"
    chans = {c.topic: c for c in info.channels}
    assert chans[SONAR].message_encoding == "msgpack" and chans[SONAR].schema.name == "quadscout.Range/1"
    assert chans[CLOCK].schema.encoding == "jsonschema"


def test_sigint_finalises_the_file_with_every_key(recorded):
    msgs, _, summary = read_mcap(recorded / "sigint.mcap")
    topics = {ch.topic for _, ch, _ in msgs}
    assert {SONAR, CLOCK} <= topics
    assert any("/status/" in t for t in topics)  # the default is every key of the vehicle: heartbeats too
    assert summary is not None and summary.statistics.message_count == len(msgs) > 20


def test_replay_publishes_in_order_with_encodings_and_pacing(recorded, tmp_path):
    msgs, _, _ = read_mcap(recorded / "run.mcap")
    port = free_port()
    router = open_router(port)
    try:
        sess = client(port)
        col = Collector(sess)
        time.sleep(0.5)
        ep = f"tcp/127.0.0.1:{port}"
        t0 = time.monotonic()
        r = subprocess.run(quadscout_cmd("replay", str(recorded / "run.mcap"), "--rate", "2", "--connect", ep),
                           cwd=REPO, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        wait_until(lambda: len(col.items) >= len(msgs), 5.0, "every replayed message")
        got = defaultdict(list)
        for wall, key, payload, enc in col.items:
            got[key].append((wall, payload, enc))
        for key in (SONAR, CLOCK):
            want = [(m.data, ch.metadata["encoding"]) for _, ch, m in msgs if ch.topic == key]
            assert [(p, e) for _, p, e in got[key]] == want  # same bytes, same encoding, same order
        # paced by log time at rate 2: the replay took about half the recorded span
        span = (msgs[-1][2].log_time - msgs[0][2].log_time) * 1e-9
        walls = [w for w, _, _ in got[SONAR]]
        assert walls[-1] - walls[0] == pytest.approx(span / 2, abs=0.4)
        assert time.monotonic() - t0 > span / 2 - 0.2
        # --only: just the sonar, at full speed
        col.items.clear()
        r = subprocess.run(quadscout_cmd("replay", str(recorded / "run.mcap"), "--rate", "max", "--only",
                                         "sensor/sonar", "--connect", ep),
                           cwd=REPO, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        n_sonar = sum(1 for _, ch, _ in msgs if ch.topic == SONAR)
        wait_until(lambda: len(col.items) >= n_sonar, 5.0, "the sonar messages")
        time.sleep(0.3)
        assert {k for _, k, _, _ in col.items} == {SONAR} and len(col.items) == n_sonar
        sess.close()
    finally:
        router.close()


def test_replay_helpers():
    assert parse_rate("max") == float("inf") and parse_rate("0.5") == 0.5
    with pytest.raises(ValueError):
        parse_rate("0")
    assert is_latched("quadscout/uav1/map/grid") and is_latched("quadscout/uav1/sync/mapper")
    assert not is_latched("quadscout/uav1/sensor/scan")
    s = json_schema(M.LaserScan)
    assert s["properties"]["ranges"]["properties"]["dtype"]["const"] == "<f4"
    assert s["title"] == "quadscout.LaserScan/1"


def test_replay_of_a_missing_file_is_an_error():
    r = subprocess.run(quadscout_cmd("replay", "/nonexistent/run.mcap"), cwd=REPO, capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 2 and "no such file" in r.stderr
