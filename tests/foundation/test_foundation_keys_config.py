"""Key building and config validation."""

from __future__ import annotations

from pathlib import Path

import pytest

from quadscout.common import keys as K
from quadscout.common.config import ConfigError, load_config, parse_override


def test_keys() -> None:
    k = K.Keys("uav7")
    assert k.data(K.SENSOR_SCAN) == "quadscout/uav7/sensor/scan"
    assert k.liveliness("mapper") == "@quadscout/uav7/node/mapper"
    assert k.heartbeat("mapper") == "quadscout/uav7/status/mapper"
    assert k.progress("sim") == "quadscout/uav7/sync/sim"
    assert k.topic_of("quadscout/uav7/map/grid") == "map/grid"
    assert K.split_key("quadscout/uav7/state/pose") == ("uav7", "state/pose")
    for bad in ("a/b", "*", "", "x y", "$x"):
        with pytest.raises(ValueError):
            K.Keys(bad)


def test_every_produced_topic_has_a_message_type() -> None:
    from quadscout.common import messages as M

    assert all(M.expected_type(t) is not None for t in K.PRODUCERS)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "stack.toml"
    p.write_text(text)
    return p


def expect_error(path: Path, key: str, words: str, overrides: tuple[str, ...] = ()) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides, check_services=False)
    e = info.value
    # a value an override set is blamed on the override, not on the file
    blamed = next((f"--set {o}" for o in overrides if o.split("=", 1)[0].strip() == key), str(path))
    assert e.source == blamed, e
    assert e.key == key, e
    assert words in e.expected, e
    assert blamed in str(e)


def test_demo_config_loads() -> None:
    cfg = load_config("configs/demo.toml")
    assert cfg.stack.services == ["demo_talker", "demo_listener"]
    assert cfg.service("demo_talker").rate == 20.0


def test_unknown_key_wrong_type_out_of_range(tmp_path: Path) -> None:
    expect_error(write(tmp_path, "[stack]\nvehicel = 'x'\n"), "stack.vehicel", "unknown key")
    expect_error(write(tmp_path, "[stack]\nseed = 'zero'\n"), "stack.seed", "integer")
    expect_error(write(tmp_path, "[stack]\nseed = -1\n"), "stack.seed", "≥ 0")
    expect_error(write(tmp_path, "[stack]\nlockstep = 1\n"), "stack.lockstep", "true or false")
    expect_error(write(tmp_path, "[stack]\non_stall = 'panic'\n"), "stack.on_stall", "one of")
    expect_error(write(tmp_path, "[stack]\nrtf = 'fast'\n"), "stack.rtf", "positive number")
    expect_error(write(tmp_path, "[stack]\nrtf = -2\n"), "stack.rtf", "positive number")
    expect_error(write(tmp_path, "[nosuchservice]\nx = 1\n"), "nosuchservice", "unknown section")
    expect_error(write(tmp_path, "[demo_talker]\nrate = 0.0\n"), "demo_talker.rate", "≥ 0.1")
    expect_error(write(tmp_path, "[stack\n"), "<file>", "not valid TOML")
    expect_error(write(tmp_path, "[stack]\nlockstep_delay = 0.02\nsync_period = 0.015\n"), "stack.sync_period",
                 "lockstep_delay / 2")
    expect_error(tmp_path / "missing.toml", "<file>", "no such file")


def test_missing_service_is_named(tmp_path: Path) -> None:
    p = write(tmp_path, "[stack]\nservices = ['demo_talker', 'warp_drive']\n")
    with pytest.raises(ConfigError, match="warp_drive"):
        load_config(p)


def test_overrides(tmp_path: Path) -> None:
    p = write(tmp_path, "[demo_talker]\nrate = 5.0\n")
    cfg = load_config(p, ["demo_talker.rate=50", "stack.rtf=3", "stack.services=['demo_talker']"])
    assert cfg.service("demo_talker").rate == 50.0
    assert cfg.stack.rtf_value() == 3.0
    assert cfg.stack.services == ["demo_talker"]
    expect_error(p, "demo_talker.amplitude", "number", ("demo_talker.amplitude=loud",))
    assert parse_override("stack.map=map2") == (["stack", "map"], "map2")
    with pytest.raises(ConfigError):
        parse_override("nothing")


def test_defaults_filled_in_for_reports() -> None:
    d = load_config("configs/demo.toml").to_dict()
    assert d["supervisor"]["restart_limit"] == 3 and d["stack"]["vehicle"] == "uav1"
