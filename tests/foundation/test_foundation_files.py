"""Files as thoroughly as messages (issue 18, item 6): every file input — world, config, MCAP recording,
map_server YAML and PGM — against the same table of bad files: empty, binary, truncated, an unknown key, a
wrong type, out of range, unusable anchors, huge. Each is a clear error naming the file and the field or line;
none is a silent success. (CARMEN logs: tests/mapper; credential files: test_foundation_access.py.)"""

from __future__ import annotations

import io
import math
import subprocess

import msgpack
import numpy as np
import pytest
from mcap.writer import Writer

from quadscout.common import messages as M
from quadscout.common.config import ConfigError, load_config
from quadscout.common.grids import GridSpec
from quadscout.common.mapio import MapFileError, load_map_server, save_map_server
from quadscout.common.world import MAX_FILE_BYTES, WorldError, load_world
from quadscout.replay import RecordingError, Replayer

from ..conftest import REPO, free_port, quadscout_cmd, router_at
from ..worlds import room_walls, world_toml

BINARY = bytes(range(256)) * 4

# --- world files ---------------------------------------------------------------------------------------

WORLD = world_toml(
    "box room",
    40.0,
    [*room_walls(8, 5)[:3], {**room_walls(8, 5)[3], "thickness": 0.2}],
    anchors={1: [0.2, 0.2, 2.0], 2: [7.8, 0.2, 2.0], 3: [4.0, 4.8, 2.0]},
    starts=[{"position": [2.0, 2.0]}],
)

WORLD_CASES = [
    ("empty", b"", "field 'name'"),
    ("binary", BINARY, "not UTF-8"),
    ("truncated", WORLD[: WORLD.index("to = [8, 5]") + 5].encode(), "not valid TOML"),
    ("unknown key", WORLD.replace("thickness = 0.2", "thicknes = 0.2").encode(), "walls[3].thicknes"),
    ("wrong type", WORLD.replace("floor_area = 40.0", 'floor_area = "big"').encode(), "field 'floor_area'"),
    ("out of range", WORLD.replace("thickness = 0.2", "thickness = -0.2").encode(), "walls[3].thickness"),
    ("floor larger than the building", WORLD.replace("40.0", "4000.0").encode(), "field 'floor_area'"),
    ("anchor under the floor", WORLD.replace("[4.0, 4.8, 2.0]", "[4.0, 4.8, -1.0]").encode(), "anchors[2].position"),
    ("anchors outside the world", WORLD.replace("[0.2, 0.2, 2.0]", "[-50.0, 0.2, 2.0]")
     .replace("[7.8, 0.2, 2.0]", "[60.0, 0.2, 2.0]").encode(), "field 'anchors'"),
    ("no anchors", WORLD[: WORLD.index("[[anchors]]")].encode() + b'[[starts]]\nposition = [2.0, 2.0]\n',
     "field 'anchors'"),
    ("huge file", WORLD.encode() + b"#" * MAX_FILE_BYTES, "more than"),
    ("huge extent", WORLD.replace("to = [8, 0]", "to = [5000, 0]").encode(), "within 1000 m"),
]


@pytest.mark.parametrize(("case", "content", "field"), WORLD_CASES, ids=[c[0] for c in WORLD_CASES])
def test_a_bad_world_file_is_a_clear_error(tmp_path, case, content, field) -> None:
    p = tmp_path / "world.toml"
    p.write_bytes(content)
    with pytest.raises(WorldError) as info:
        load_world(p)
    assert str(p) in str(info.value) and field in str(info.value), str(info.value)


def test_the_good_world_loads_and_a_bad_one_fails_on_the_command_line(tmp_path) -> None:
    good = tmp_path / "good.toml"
    good.write_text(WORLD)
    assert len(load_world(good).anchors) == 3
    bad = tmp_path / "bad.toml"
    bad.write_bytes(WORLD_CASES[8][1])
    out = subprocess.run(quadscout_cmd("map", "render", str(bad), "-o", str(tmp_path / "x.png")), cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and str(bad) in out.stderr and "anchors" in out.stderr, out.stderr


# --- stack configs -------------------------------------------------------------------------------------

CONFIG = """[stack]
seed = 3
services = ["sim", "sensors"]
[mapper]
resolution = 0.05
"""

CONFIG_CASES = [
    ("binary", BINARY, "<file>", "UTF-8"),
    ("truncated", CONFIG[: CONFIG.index("sensors") + 3].encode(), "<file>", "not valid TOML"),
    ("unknown key", CONFIG.replace("seed = 3", "sead = 3").encode(), "stack.sead", "unknown key"),
    ("unknown section", CONFIG.replace("[mapper]", "[mappr]").encode(), "mappr", "unknown section"),
    ("wrong type", CONFIG.replace("seed = 3", 'seed = "three"').encode(), "stack.seed", "integer"),
    ("out of range", CONFIG.replace("seed = 3", "seed = -3").encode(), "stack.seed", "≥ 0"),
    ("out of range (service)", CONFIG.replace("0.05", "-1.0").encode(), "mapper", "resolution"),
    ("huge", CONFIG.encode() + b"#" * 2**20, "<file>", "at most"),
]


@pytest.mark.parametrize(("case", "content", "key", "what"), CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES])
def test_a_bad_config_file_is_a_clear_error(tmp_path, case, content, key, what) -> None:
    p = tmp_path / "stack.toml"
    p.write_bytes(content)
    with pytest.raises(ConfigError) as info:
        load_config(p)
    assert str(p) in str(info.value) and key in str(info.value) and what in str(info.value), str(info.value)


def test_an_empty_config_starts_nothing_and_says_so(tmp_path) -> None:
    p = tmp_path / "empty.toml"
    p.write_bytes(b"")
    assert load_config(p).stack.services == []  # valid TOML, every default: nothing to run
    out = subprocess.run(quadscout_cmd("up", str(p)), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "stack.services" in out.stderr and str(p) in out.stderr, out.stderr
    bad = tmp_path / "bad.toml"
    bad.write_bytes(CONFIG_CASES[0][1])
    out = subprocess.run(quadscout_cmd("up", str(bad)), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and str(bad) in out.stderr, out.stderr


# --- MCAP recordings -----------------------------------------------------------------------------------

SONAR = "quadscout/uav1/sensor/sonar"


def recording(messages: list[tuple[str, bytes, str]]) -> bytes:
    """An MCAP file as `quadscout record` writes it: one channel per key, its Zenoh encoding in the metadata."""
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    channels: dict[tuple[str, str], int] = {}
    for i, (key, payload, enc) in enumerate(messages):
        if (key, enc) not in channels:
            channels[(key, enc)] = w.register_channel(key, "msgpack", 0, {"encoding": enc})
        w.add_message(channels[(key, enc)], log_time=1000 * i, data=payload, publish_time=1000 * i)
    w.finish()
    return buf.getvalue()


def sonar(r: float = 1.0) -> tuple[str, bytes, str]:
    payload, enc = M.encode(M.Range(M.Header(0.1, 1, "sonar"), r, 0.03, 3.0, 0.5))
    return SONAR, payload, enc


class FakeSession:
    """Enough of a Zenoh session for the Replayer's Bus: what is published is kept."""

    def __init__(self) -> None:
        self.put: list[tuple[str, bytes]] = []

    def declare_publisher(self, key, **kw):
        return type("P", (), {"put": lambda _, payload: self.put.append((key, payload)), "undeclare": lambda _: None})()

    def declare_queryable(self, key, cb):
        return type("Q", (), {"undeclare": lambda _: None})()

    def close(self) -> None:
        pass


GOOD_MCAP = recording([sonar(), sonar(1.1), sonar(1.2)])
NAN_WIRE = M.to_dict(M.Range(M.Header(0.1, 1, "sonar"), 1.0, 0.03, 3.0, 0.5))
NAN_WIRE["range"] = math.nan

MCAP_CASES = [
    ("empty", b"", "error", "empty or not an MCAP"),
    ("binary", BINARY, "error", "not an MCAP recording"),
    ("truncated", GOOD_MCAP[: len(GOOD_MCAP) // 3], "error-or-cut", "cut short"),
    ("unknown key", recording([sonar(), ("elsewhere/x", sonar()[1], sonar()[2])]), "skipped",
     "not a quadscout data key"),
    ("wrong type", recording([sonar(), (SONAR, M.encode(M.Clock())[0], M.Clock.ENCODING)]), "skipped",
     "carries Range, not Clock"),
    ("out of range", recording([sonar(), (SONAR, msgpack.packb(NAN_WIRE), M.Range.ENCODING)]), "skipped",
     "NaN"),
    ("huge", recording([sonar(), (SONAR, b"\x00" * 4096, M.Range.ENCODING)]), "skipped-huge", "more than the limit"),
]


@pytest.mark.parametrize(("case", "content", "outcome", "what"), MCAP_CASES, ids=[c[0] for c in MCAP_CASES])
def test_a_bad_recording_is_a_clear_error_or_its_bad_messages_are_skipped(tmp_path, monkeypatch, case, content,
                                                                          outcome, what) -> None:
    if outcome == "skipped-huge":
        monkeypatch.setattr(M, "MAX_PAYLOAD_BYTES", 1024)  # a payload over the decoder's limit, in small
    p = tmp_path / "run.mcap"
    p.write_bytes(content)
    session = FakeSession()
    rp = Replayer(p, session, rate=float("inf"))
    if outcome == "error":
        with pytest.raises(RecordingError, match=what) as info:
            rp.run()
        assert str(p) in str(info.value)
        return
    try:
        rp.run()
    except RecordingError as e:  # cut inside the first chunk: nothing to keep, and it says so
        assert outcome == "error-or-cut" and str(p) in str(e)
        return
    if outcome == "error-or-cut":
        assert what in rp.truncated and str(p) in rp.truncated
        return
    assert rp.count == 1 and rp.bad == 1 and [k for k, _ in session.put] == [SONAR]  # the good one only
    assert len(rp.problems) == 1 and str(p) in rp.problems[0] and "message 2" in rp.problems[0]
    assert what in rp.problems[0], rp.problems[0]


def test_replay_of_a_file_with_nothing_valid_is_an_error_on_the_command_line(tmp_path) -> None:
    p = tmp_path / "bad.mcap"
    p.write_bytes(recording([("elsewhere/x", b"junk", "application/octet-stream")]))
    ep = f"tcp/127.0.0.1:{free_port()}"  # a plain router, as a replay stack would have
    with router_at(ep):
        out = subprocess.run(quadscout_cmd("replay", str(p), "--rate", "max", "--connect", ep), cwd=REPO,
                             capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and "no valid message" in out.stderr and "message 1" in out.stderr, out.stderr
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with router_at(ep):
        out = subprocess.run(quadscout_cmd("replay", str(empty), "--connect", ep), cwd=REPO,
                             capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and str(empty) in out.stderr, out.stderr


# --- map_server YAML + PGM -----------------------------------------------------------------------------

YAML = "image: map.pgm\nresolution: 0.05\norigin: [-1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"

YAML_CASES = [
    ("empty", b"", "image: missing"),
    ("binary", BINARY, "not UTF-8"),
    ("truncated", YAML[: YAML.index("origin") + 14].encode(), "line 3: origin"),
    ("unknown key", (YAML + "colour: red\n").encode(), "line 7: unknown key 'colour'"),
    ("wrong type", YAML.replace("0.05", "fine").encode(), "line 2: resolution: expected a number"),
    ("out of range", YAML.replace("0.65", "1.65").encode(), "line 5: occupied_thresh"),
    ("thresholds swapped", YAML.replace("0.196", "0.9").encode(), "free_thresh"),
    ("duplicate", (YAML + "resolution: 0.1\n").encode(), "line 7: resolution given twice"),
    ("not a key: value line", (YAML + "just words\n").encode(), "line 7: expected 'key: value'"),
    ("huge", (YAML + "#" * 70000 + "\n").encode(), "more than"),
]


def write_map(tmp_path) -> tuple[np.ndarray, str]:
    data = np.zeros((30, 40), np.int8)
    data[0, :] = 100
    data[10:12, 5:9] = -1
    yaml = save_map_server(str(tmp_path / "map.pgm"), GridSpec(-1.0, 2.0, 0.05, 40, 30), data)
    return data, yaml


@pytest.mark.parametrize(("case", "content", "what"), YAML_CASES, ids=[c[0] for c in YAML_CASES])
def test_a_bad_map_yaml_is_a_clear_error(tmp_path, case, content, what) -> None:
    write_map(tmp_path)
    p = tmp_path / "map.yaml"
    p.write_bytes(content)
    with pytest.raises(MapFileError) as info:
        load_map_server(str(p))
    assert str(p) in str(info.value) and what in str(info.value), str(info.value)


PGM_HEADER = b"P5\n# quadscout\n40 30\n255\n"
PGM_CASES = [
    ("empty", b"", "header: truncated after 0"),
    ("binary", BINARY, "header: magic"),
    ("truncated header", b"P5\n40 ", "header: truncated after 2"),
    ("a comment to the end", b"P5\n# no end", "comment runs to the end"),
    ("truncated pixels", PGM_HEADER + bytes(100), "pixels: truncated: 100 of 1200"),
    ("bytes after the pixels", PGM_HEADER + bytes(1200 + 7), "7 bytes after"),
    ("wrong type", b"P5\n40 thirty\n255\n" + bytes(1200), "height: expected a positive integer"),
    ("out of range", b"P5\n40 30\n65535\n" + bytes(2400), "maxval: expected 1-255"),
    ("ASCII PGM", b"P2\n40 30\n255\n0 0 0\n", "magic b'P2'"),
    ("huge", b"P5\n100000 100000\n255\n", "width x height"),
]


@pytest.mark.parametrize(("case", "content", "what"), PGM_CASES, ids=[c[0] for c in PGM_CASES])
def test_a_bad_pgm_is_a_clear_error(tmp_path, case, content, what) -> None:
    write_map(tmp_path)
    (tmp_path / "map.pgm").write_bytes(content)
    with pytest.raises(MapFileError) as info:
        load_map_server(str(tmp_path / "map.yaml"))
    assert str(tmp_path / "map.pgm") in str(info.value) and what in str(info.value), str(info.value)


def test_a_good_map_round_trips_and_a_missing_image_is_named(tmp_path) -> None:
    data, yaml = write_map(tmp_path)
    spec, occ = load_map_server(yaml)
    assert spec == GridSpec(-1.0, 2.0, 0.05, 40, 30) and np.array_equal(occ, data)
    (tmp_path / "map.pgm").unlink()
    with pytest.raises(MapFileError, match="no such file"):
        load_map_server(yaml)
